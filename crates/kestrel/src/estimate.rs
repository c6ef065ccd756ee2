//! Estimating the state and slowly varying parameters of any generated model.
//!
//! [`Ekf`] is an extended Kalman filter on the augmented state `z = [x; d]`,
//! where `d` is a chosen subset of the model's parameters (e.g. a
//! disturbance force) modelled as a random walk:
//!
//! ```text
//! x+ = F(x, u, p(d), h) + w_x,    d+ = d + w_d,    y = x[rows] + v
//! ```
//!
//! The prediction uses the generated RK4 step and its sensitivities:
//! `A = dF/dx` from `rk4_sens` and `dF/dd`, the columns of `dF/dp` of the
//! estimated parameters, from `rk4_psens`. The measurement is the state,
//! or chosen rows of it. Noise is given as densities (standard deviation
//! per √s) so that the filter does not depend on the step length; all
//! matrices are preallocated by [`Ekf::new`] and no call after it
//! allocates. A rejected call (bad measurement, non-finite input, a kernel
//! failure) leaves the filter as it was.
//!
//! **Actuator lag.** With [`EkfSettings::input_time_constant`] `τ` the input
//! acting on the model is not the commanded one but follows it through a
//! first-order lag, `u_a' = (u − u_a) / τ` (e.g. motors whose thrust lags
//! the command). A filter that predicts with the command sees the lag as a
//! model error and puts it into `d`, where the controller then fights it.
//! The lag is known (the commands are the filter's own inputs and `τ` is a
//! setting), so the filter carries `u_a` as a deterministic input state
//! rather than estimating it: each prediction holds the mean of `u_a` over
//! the step, `u + (u_a − u) (τ/h)(1 − e^{−h/τ})` (exact for the first-order
//! lag of a held command), and then advances `u_a ← u + (u_a − u) e^{−h/τ}`.
//! This keeps `[x; d]` and its kernels as they are; modelling the lag in
//! the OCP as well would need new thrust states in the generated model.
//!
//! **Held parameters.** [`Ekf::hold_parameters`] keeps chosen entries of
//! `d` out of the measurement updates (a Schmidt, "consider", update: their
//! estimate and variance stay, their correlation with the rest is updated
//! consistently), e.g. while a force the model does not have (a ground
//! contact) would otherwise be taken for a disturbance.
//!
//! **Sudden changes.** A small random walk keeps the estimate of `d`
//! quiet under sensor noise but learns a sudden change (a gust's onset)
//! slowly; a large one learns it fast and passes the noise on.
//! [`EkfSettings::innovation_gate`] gives both: a small walk, and a jump of
//! `d`'s variance whenever a measurement does not fit the prediction
//! ([`InnovationGate`]).
//!
//! ```ignore
//! let settings = EkfSettings::new::<NX, NP>(vec![param::FEXT_X, param::FEXT_Y, param::FEXT_Z]);
//! let mut ekf = Ekf::<Quadrotor, NX, NU, NP>::new(&settings, &x0, &Quadrotor::default_parameters())?;
//! // each control step: the input applied over the last period, then the measured state
//! ekf.step(&u_prev, dt, y.as_slice())?;
//! ocp.set_all_parameters(ekf.parameters().as_slice())?;
//! ```

use nalgebra::{DMatrix, DVector, SVector};

use crate::error::{ModelError, first_non_finite};
use crate::model::{Kernels, Model, ParameterSensitivities, StepSensitivities, check_inputs};

/// Errors of the estimator. After any of them the filter is unchanged
/// and usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimateError {
    /// Inconsistent settings (at construction only).
    #[error("estimator settings: {0}")]
    Settings(String),
    /// The measurement has the wrong length or a non-finite entry.
    #[error("measurement rejected: {0}")]
    Measurement(ModelError),
    /// The input, step or initial values were rejected, or a kernel failed.
    #[error("estimator: {0}")]
    Model(#[from] ModelError),
    /// The innovation covariance is not positive definite (the covariance
    /// lost its definiteness, e.g. with zero noise everywhere).
    #[error("the innovation covariance is not positive definite")]
    Covariance,
    /// The update produced a non-finite estimate or covariance.
    #[error("the update produced a non-finite estimate")]
    NonFiniteEstimate,
}

/// What an [`Ekf`] estimates and how noisy it assumes things are.
///
/// Densities are standard deviations per √s: over a step `h` a random walk
/// of density `σ` moves by `σ √h` (variance `σ² h`).
#[derive(Debug, Clone, PartialEq)]
pub struct EkfSettings {
    /// Indices of the estimated parameters (the `d` of `[x; d]`).
    pub estimated: Vec<usize>,
    /// Indices of the measured states, in the order of the measurement.
    pub measured: Vec<usize>,
    /// Process noise density of each state (`NX` entries): the model error
    /// the filter attributes to the state rather than to `d`.
    pub state_noise: Vec<f64>,
    /// Random-walk density of each estimated parameter: how fast it may
    /// change (larger converges faster and is noisier).
    pub parameter_noise: Vec<f64>,
    /// Standard deviation of each measured row.
    pub measurement_noise: Vec<f64>,
    /// Initial standard deviation of each state (`NX` entries).
    pub initial_state_std: Vec<f64>,
    /// Initial standard deviation of each estimated parameter.
    pub initial_parameter_std: Vec<f64>,
    /// Time constant (s) of a first-order lag between the commanded input
    /// and the one acting on the model, see the [module docs](self);
    /// `None`: the input acts at once.
    pub input_time_constant: Option<f64>,
    /// Noise-level switching on an innovation outlier, see
    /// [`InnovationGate`]; `None`: the parameter noise is fixed.
    pub innovation_gate: Option<InnovationGate>,
}

/// Opens the estimated parameters' covariance when a measurement does not
/// fit the prediction, so that a sudden change (a gust's onset) is learnt
/// within a few updates while a small random walk keeps the estimate quiet
/// the rest of the time (the noise-level switching of Bar-Shalom, Li and
/// Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
/// §11.7).
///
/// At each update the filter computes the normalised innovation squared
/// `ε = ν_Rᵀ S_RR⁻¹ ν_R` of the measured rows `R` a jump of the parameters
/// shows in (`rows`; all of them when empty), chi-square with `|R|` degrees
/// of freedom when the model holds. When `ε` exceeds `threshold`, the filter
/// takes each free estimated parameter to have jumped, with variance
/// `parameter_std[c]²`, at the start of the step just predicted, and forms
/// the update again with that prior, so that the same measurement already
/// moves the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct InnovationGate {
    /// The value of `ε` above which the gate opens; e.g. the 99.9 % point of
    /// the chi-square distribution with as many degrees of freedom as the
    /// test has rows (16.3 for 3, 34.5 for 13), or larger to open only on
    /// clear changes.
    pub threshold: f64,
    /// The standard deviation added to each estimated parameter (in the
    /// order of [`EkfSettings::estimated`]) when the gate opens.
    pub parameter_std: Vec<f64>,
    /// The rows of the measurement (positions in [`EkfSettings::measured`])
    /// the test uses; empty: all. Limiting it to the rows the gated
    /// parameters move first (e.g. the velocity for a force) keeps a model
    /// error elsewhere (e.g. clipped actuators in the rotation) from opening
    /// the gate.
    pub rows: Vec<usize>,
}

impl EkfSettings {
    /// Estimates the parameters `estimated` from a full-state measurement,
    /// with unit noise everywhere: a starting point to scale per model.
    #[must_use]
    pub fn new<const NX: usize, const NP: usize>(estimated: Vec<usize>) -> Self {
        let nd = estimated.len();
        Self {
            estimated,
            measured: (0..NX).collect(),
            state_noise: vec![1.0; NX],
            parameter_noise: vec![1.0; nd],
            measurement_noise: vec![1.0; NX],
            initial_state_std: vec![1.0; NX],
            initial_parameter_std: vec![1.0; nd],
            input_time_constant: None,
            innovation_gate: None,
        }
    }

    fn check<const NX: usize, const NP: usize>(&self) -> Result<(), EstimateError> {
        let bad = |m: String| Err(EstimateError::Settings(m));
        let nd = self.estimated.len();
        let m = self.measured.len();
        if m == 0 {
            return bad("no measured state".into());
        }
        for (what, indices, limit) in [("estimated", &self.estimated, NP), ("measured", &self.measured, NX)] {
            for (i, &j) in indices.iter().enumerate() {
                if j >= limit {
                    return bad(format!("{what} index {j} is out of range (0..{limit})"));
                }
                if indices[..i].contains(&j) {
                    return bad(format!("{what} index {j} is listed twice"));
                }
            }
        }
        let lengths = [
            ("state_noise", &self.state_noise, NX, true),
            ("parameter_noise", &self.parameter_noise, nd, true),
            ("measurement_noise", &self.measurement_noise, m, false),
            ("initial_state_std", &self.initial_state_std, NX, true),
            ("initial_parameter_std", &self.initial_parameter_std, nd, true),
        ];
        for (what, values, n, zero_ok) in lengths {
            if values.len() != n {
                return bad(format!("{what} has {} entries, expected {n}", values.len()));
            }
            // A zero measurement noise would make the innovation covariance
            // singular as soon as the state is known exactly.
            if let Some(v) = values.iter().find(|v| !(v.is_finite() && (**v > 0.0 || (zero_ok && **v == 0.0)))) {
                let need = if zero_ok { "finite and not negative" } else { "finite and positive" };
                return bad(format!("{what} has the entry {v}; each must be {need}"));
            }
        }
        if let Some(tau) = self.input_time_constant {
            if !(tau.is_finite() && tau > 0.0) {
                return bad(format!("input_time_constant is {tau}; it must be finite and positive"));
            }
        }
        if let Some(gate) = &self.innovation_gate {
            if !(gate.threshold.is_finite() && gate.threshold > 0.0) {
                return bad(format!("innovation_gate.threshold is {}; it must be finite and positive", gate.threshold));
            }
            if gate.parameter_std.len() != nd {
                return bad(format!(
                    "innovation_gate.parameter_std has {} entries, expected {nd}",
                    gate.parameter_std.len()
                ));
            }
            if let Some(v) = gate.parameter_std.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
                return bad(format!(
                    "innovation_gate.parameter_std has the entry {v}; each must be finite and not negative"
                ));
            }
            for (i, &r) in gate.rows.iter().enumerate() {
                if r >= m {
                    return bad(format!("innovation_gate.rows has the row {r}; the measurement has {m}"));
                }
                if gate.rows[..i].contains(&r) {
                    return bad(format!("innovation_gate.rows lists the row {r} twice"));
                }
            }
        }
        Ok(())
    }
}

/// [`InnovationGate`] as the filter keeps it.
#[derive(Debug)]
struct GateState {
    threshold: f64,
    /// `parameter_std²`.
    added: DVector<f64>,
    /// The rows of the test (all when the settings give none).
    rows: Vec<usize>,
    /// `S` on those rows, factored in place.
    s: DMatrix<f64>,
    whitened: DVector<f64>,
}

/// An extended Kalman filter on `[x; d]` for model `M`, see the [module
/// docs](self).
#[derive(Debug)]
pub struct Ekf<M, const NX: usize, const NU: usize, const NP: usize> {
    kernels: Kernels<M, NX, NU, NP>,
    estimated: Vec<usize>,
    measured: Vec<usize>,
    /// Process noise densities squared, per augmented entry.
    q: DVector<f64>,
    /// Measurement variances.
    r: DVector<f64>,
    x: SVector<f64, NX>,
    /// All parameters; the estimated entries are the filter's `d`.
    p: SVector<f64, NP>,
    cov: DMatrix<f64>,
    innovation: DVector<f64>,
    /// The lag of the input, [`EkfSettings::input_time_constant`].
    input_lag: Option<f64>,
    /// The input acting on the model under that lag (`None` until the first
    /// prediction or [`Ekf::set_acting_input`]).
    acting: Option<SVector<f64, NU>>,
    /// Per estimated parameter: kept out of the updates.
    held: Vec<bool>,
    /// [`EkfSettings::innovation_gate`] and its scratch.
    gate: Option<GateState>,
    /// `ε` of the last successful update.
    nis: f64,
    /// Updates at which the gate opened.
    gate_openings: usize,
    /// Whether `phi_t` holds the transition of a prediction not yet
    /// followed by an update.
    predicted: bool,
    /// Set by [`Ekf::suspend_innovation_gate`].
    gate_suspended: bool,
    // Scratch, sized once.
    sens: StepSensitivities<NX, NU>,
    psens: ParameterSensitivities<NX, NP>,
    /// `Φᵀ`, the transposed transition of `[x; d]`.
    phi_t: DMatrix<f64>,
    tmp: DMatrix<f64>,
    /// The covariance before a [`Ekf::step`], to undo its prediction.
    saved: DMatrix<f64>,
    cov_next: DMatrix<f64>,
    /// The prior of an update: the covariance, opened by the gate.
    prior: DMatrix<f64>,
    /// `L⁻¹ ν`, whose squared norm is `ε`.
    whitened: DVector<f64>,
    s: DMatrix<f64>,
    /// `H P`, then overwritten by `Kᵀ = S⁻¹ H P`.
    kt: DMatrix<f64>,
    hp: DMatrix<f64>,
    delta: DVector<f64>,
}

impl<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize> Ekf<M, NX, NU, NP> {
    /// A filter at the state `x0` and parameters `p0` (the estimated entries
    /// are the initial guesses, the others stay fixed), with the initial
    /// covariance of `settings`.
    ///
    /// # Errors
    /// [`EstimateError::Settings`] for inconsistent settings or a model
    /// without the parameter-sensitivity kernel; [`EstimateError::Model`]
    /// for non-finite `x0`, `p0` or a kernel that does not match `M`.
    pub fn new(settings: &EkfSettings, x0: &SVector<f64, NX>, p0: &SVector<f64, NP>) -> Result<Self, EstimateError> {
        settings.check::<NX, NP>()?;
        check_inputs(x0, &SVector::<f64, NU>::zeros(), p0)?;
        let kernels = Kernels::<M, NX, NU, NP>::new()?;
        if !kernels.has_parameter_sensitivity() {
            return Err(EstimateError::Settings(format!(
                "model `{}` has no parameter-sensitivity kernel (`rk4_psens`); regenerate it",
                M::NAME
            )));
        }
        let nd = settings.estimated.len();
        let (n, m) = (NX + nd, settings.measured.len());
        let square = |v: &f64| v * v;
        let q = DVector::from_iterator(n, settings.state_noise.iter().chain(&settings.parameter_noise).map(square));
        let mut filter = Self {
            kernels,
            estimated: settings.estimated.clone(),
            measured: settings.measured.clone(),
            q,
            r: DVector::from_iterator(m, settings.measurement_noise.iter().map(square)),
            x: *x0,
            p: *p0,
            cov: DMatrix::zeros(n, n),
            innovation: DVector::zeros(m),
            input_lag: settings.input_time_constant,
            acting: None,
            held: vec![false; nd],
            gate: settings.innovation_gate.as_ref().map(|g| {
                let rows = if g.rows.is_empty() { (0..m).collect() } else { g.rows.clone() };
                let k = rows.len();
                GateState {
                    threshold: g.threshold,
                    added: DVector::from_iterator(nd, g.parameter_std.iter().map(square)),
                    rows,
                    s: DMatrix::zeros(k, k),
                    whitened: DVector::zeros(k),
                }
            }),
            nis: 0.0,
            gate_openings: 0,
            predicted: false,
            gate_suspended: false,
            sens: StepSensitivities::default(),
            psens: ParameterSensitivities::default(),
            phi_t: DMatrix::zeros(n, n),
            tmp: DMatrix::zeros(n, n),
            saved: DMatrix::zeros(n, n),
            cov_next: DMatrix::zeros(n, n),
            prior: DMatrix::zeros(n, n),
            whitened: DVector::zeros(m),
            s: DMatrix::zeros(m, m),
            kt: DMatrix::zeros(m, n),
            hp: DMatrix::zeros(m, n),
            delta: DVector::zeros(n),
        };
        filter.reset_covariance(settings);
        Ok(filter)
    }

    fn reset_covariance(&mut self, settings: &EkfSettings) {
        self.cov.fill(0.0);
        for (i, v) in settings.initial_state_std.iter().chain(&settings.initial_parameter_std).enumerate() {
            self.cov[(i, i)] = v * v;
        }
    }

    /// Restarts at `x0`, `p0` with the initial covariance of `settings`
    /// (which must be the settings the filter was built with, up to the
    /// initial standard deviations).
    ///
    /// # Errors
    /// As [`Ekf::new`]; the filter is unchanged then.
    pub fn reset(
        &mut self,
        settings: &EkfSettings,
        x0: &SVector<f64, NX>,
        p0: &SVector<f64, NP>,
    ) -> Result<(), EstimateError> {
        settings.check::<NX, NP>()?;
        if settings.estimated != self.estimated || settings.measured != self.measured {
            return Err(EstimateError::Settings("reset with other estimated or measured indices".into()));
        }
        check_inputs(x0, &SVector::<f64, NU>::zeros(), p0)?;
        self.x = *x0;
        self.p = *p0;
        self.input_lag = settings.input_time_constant;
        self.acting = None;
        self.predicted = false;
        self.nis = 0.0;
        self.gate_openings = 0;
        self.reset_covariance(settings);
        Ok(())
    }

    /// The time update over one step of length `h` with the input `u`
    /// commanded and held: `x ← F(x, u, p, h)`, `d` unchanged, `P ← Φ P Φᵀ +
    /// Q h`. With an input lag the model gets the mean acting input over the
    /// step instead of `u`, and the acting input moves towards `u` (module
    /// docs); before the first prediction it is taken to be `u` unless
    /// [`Ekf::set_acting_input`] said otherwise.
    ///
    /// # Errors
    /// [`EstimateError::Model`] for a non-finite `u`, a bad `h` or a kernel
    /// failure; the filter is unchanged then.
    pub fn predict(&mut self, u: &SVector<f64, NU>, h: f64) -> Result<(), EstimateError> {
        let (mean, acting_next) = match self.input_lag {
            None => (*u, None),
            Some(tau) => {
                let acting = self.acting.unwrap_or(*u);
                let decay = (-h / tau).exp();
                // The mean of e^{-t/τ} over [0, h]; h is checked by the kernel below.
                let mean_decay = if h > 0.0 { (tau / h) * (1.0 - decay) } else { 1.0 };
                (u + (acting - u) * mean_decay, Some(u + (acting - u) * decay))
            }
        };
        self.kernels.rk4_sensitivities_into(&self.x, &mean, &self.p, h, &mut self.sens)?;
        self.kernels.rk4_parameter_sensitivities_into(&self.x, &mean, &self.p, h, &mut self.psens)?;
        // Φᵀ, with Φ = [A, dF/dd; 0, I]; P ← Φ (P Φᵀ) as (Φᵀ)ᵀ (P Φᵀ).
        let n = self.phi_t.nrows();
        self.phi_t.fill(0.0);
        self.phi_t.view_mut((0, 0), (NX, NX)).copy_from(&self.sens.a.transpose());
        for (c, &j) in self.estimated.iter().enumerate() {
            self.phi_t.view_mut((NX + c, 0), (1, NX)).copy_from(&self.psens.dxdp.column(j).transpose());
        }
        for i in NX..n {
            self.phi_t[(i, i)] = 1.0;
        }
        gemm_into(&mut self.tmp, &self.cov, &self.phi_t);
        gemm_tr_into(&mut self.cov_next, 1.0, &self.phi_t, &self.tmp, 0.0);
        for i in 0..n {
            self.cov_next[(i, i)] += self.q[i] * h;
        }
        symmetrize(&mut self.cov_next);
        if first_non_finite(self.cov_next.as_slice()).is_some() {
            return Err(EstimateError::NonFiniteEstimate);
        }
        std::mem::swap(&mut self.cov, &mut self.cov_next);
        self.predicted = true;
        self.x = self.sens.x_next;
        if acting_next.is_some() {
            self.acting = acting_next;
        }
        Ok(())
    }

    /// Keeps the estimated parameters with `held[c]` (in the order of
    /// [`EkfSettings::estimated`]) out of the following measurement updates
    /// until called again (module docs); the prediction still lets their
    /// variance grow.
    ///
    /// # Errors
    /// [`EstimateError::Settings`] if `held` does not have one entry per
    /// estimated parameter; the filter is unchanged then.
    pub fn hold_parameters(&mut self, held: &[bool]) -> Result<(), EstimateError> {
        if held.len() != self.held.len() {
            return Err(EstimateError::Settings(format!(
                "hold_parameters: {} entries for {} estimated parameters",
                held.len(),
                self.held.len()
            )));
        }
        self.held.copy_from_slice(held);
        Ok(())
    }

    /// Sets the random-walk density of each estimated parameter (in the order
    /// of [`EkfSettings::estimated`]) for the following predictions, e.g. a
    /// faster walk while a force the model does not have acts.
    ///
    /// # Errors
    /// [`EstimateError::Settings`] for a wrong length or an entry that is
    /// negative or not finite; the filter is unchanged then.
    pub fn set_parameter_noise(&mut self, density: &[f64]) -> Result<(), EstimateError> {
        let nd = self.estimated.len();
        if density.len() != nd {
            return Err(EstimateError::Settings(format!(
                "set_parameter_noise: {} entries for {nd} estimated parameters",
                density.len()
            )));
        }
        if let Some(v) = density.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return Err(EstimateError::Settings(format!(
                "set_parameter_noise: the entry {v}; each must be finite and not negative"
            )));
        }
        for (c, v) in density.iter().enumerate() {
            self.q[NX + c] = v * v;
        }
        Ok(())
    }

    /// Keeps the [`InnovationGate`] shut in the following updates until
    /// called again with `false`, e.g. while a force the model does not have
    /// (a ground contact) makes every innovation large; `ε` is still
    /// computed. Without a gate it does nothing.
    pub fn suspend_innovation_gate(&mut self, suspended: bool) {
        self.gate_suspended = suspended;
    }

    /// Sets the input acting on the model under the lag of
    /// [`EkfSettings::input_time_constant`] (e.g. the motors' thrust at the
    /// start); without a lag it is kept but not used.
    ///
    /// # Errors
    /// [`EstimateError::Model`] for a non-finite entry; the filter is
    /// unchanged then.
    pub fn set_acting_input(&mut self, u: &SVector<f64, NU>) -> Result<(), EstimateError> {
        check_inputs(&self.x, u, &self.p)?;
        self.acting = Some(*u);
        Ok(())
    }

    /// The input acting on the model under the lag, if the filter has one
    /// (`None` without a lag or before the first prediction).
    #[must_use]
    pub fn acting_input(&self) -> Option<&SVector<f64, NU>> {
        self.input_lag.and(self.acting.as_ref())
    }

    /// The measurement update with `y`, the measured rows of the state in
    /// the order of [`EkfSettings::measured`].
    ///
    /// # Errors
    /// [`EstimateError::Measurement`] for a wrong length or a non-finite
    /// entry, [`EstimateError::Covariance`] or
    /// [`EstimateError::NonFiniteEstimate`] if the algebra fails; the
    /// filter is unchanged then.
    pub fn update(&mut self, y: &[f64]) -> Result<(), EstimateError> {
        let m = self.measured.len();
        if y.len() != m {
            return Err(EstimateError::Measurement(ModelError::Dimension {
                what: "measurement",
                expected: m,
                got: y.len(),
            }));
        }
        if let Some(index) = first_non_finite(y) {
            return Err(EstimateError::Measurement(ModelError::NonFinite {
                what: "measurement",
                index,
                value: y[index],
            }));
        }
        self.prior.copy_from(&self.cov);
        if !self.factor_innovation(y) {
            return Err(EstimateError::Covariance);
        }
        let nis = self.whitened.norm_squared();
        let opened = !self.gate_suspended && self.gate_statistic().is_some_and(|(e, threshold)| e > threshold);
        if let (true, Some(GateState { added, .. })) = (opened, &self.gate) {
            // The jump is placed at the start of the last prediction's step,
            // so that the prior carries it into the state as well (`Φ_d Δq
            // Φ_dᵀ`, `Φ_d` the columns of `d` in the transition): the same
            // measurement moves the parameters, which a jump in `d` alone,
            // uncorrelated with the measured state, would not.
            let n = self.prior.nrows();
            for (c, v) in added.iter().enumerate().filter(|(c, _)| !self.held[*c]) {
                // Without a prediction since the last update, `Φ_d` is `[0; I]`.
                let column = |i: usize| match (self.predicted, i == NX + c) {
                    (true, _) => self.phi_t[(NX + c, i)],
                    (false, true) => 1.0,
                    (false, false) => 0.0,
                };
                for j in 0..n {
                    let vj = v * column(j);
                    if vj != 0.0 {
                        for i in 0..n {
                            self.prior[(i, j)] += vj * column(i);
                        }
                    }
                }
            }
            if !self.factor_innovation(y) {
                return Err(EstimateError::Covariance);
            }
        }
        // Kᵀ = S⁻¹ H P, with the factor of S.
        self.kt.copy_from(&self.hp);
        cholesky_solve_in_place(&self.s, &mut self.kt);
        let n = self.cov.nrows();
        // δ = K ν, P ← P − K H P.
        for j in 0..n {
            self.delta[j] = self.kt.column(j).dot(&self.innovation);
        }
        // A held parameter's row of K is zero: no correction, and its rows of
        // P − K H P stay P's; its columns are updated as usual, and the rows
        // are their transpose (the Joseph form with that gain, which is the
        // optimal one on the free entries).
        for (c, _) in self.held.iter().enumerate().filter(|(_, h)| **h) {
            self.kt.column_mut(NX + c).fill(0.0);
            self.delta[NX + c] = 0.0;
        }
        self.cov_next.copy_from(&self.prior);
        gemm_tr_into(&mut self.cov_next, -1.0, &self.kt, &self.hp, 1.0);
        for (c, _) in self.held.iter().enumerate().filter(|(_, h)| **h) {
            let i = NX + c;
            for j in 0..n {
                if j < NX || !self.held[j - NX] {
                    self.cov_next[(i, j)] = self.cov_next[(j, i)];
                }
            }
        }
        symmetrize(&mut self.cov_next);
        if first_non_finite(self.cov_next.as_slice()).is_some() || first_non_finite(self.delta.as_slice()).is_some() {
            return Err(EstimateError::NonFiniteEstimate);
        }
        std::mem::swap(&mut self.cov, &mut self.cov_next);
        for i in 0..NX {
            self.x[i] += self.delta[i];
        }
        for (c, &j) in self.estimated.iter().enumerate() {
            self.p[j] += self.delta[NX + c];
        }
        self.nis = nis;
        self.gate_openings += usize::from(opened);
        self.predicted = false;
        Ok(())
    }

    /// The gate's `ε` on its rows and its threshold (`None` without a gate,
    /// or if its block of `S` is not positive definite), from
    /// [`Self::prior`] and the innovation.
    fn gate_statistic(&mut self) -> Option<(f64, f64)> {
        let gate = self.gate.as_mut()?;
        for (a, &ra) in gate.rows.iter().enumerate() {
            for (b, &rb) in gate.rows.iter().enumerate() {
                gate.s[(a, b)] = self.prior[(self.measured[ra], self.measured[rb])];
            }
            gate.s[(a, a)] += self.r[ra];
        }
        if !cholesky_in_place(&mut gate.s) {
            return None;
        }
        forward_substitute(&gate.s, |a| self.innovation[gate.rows[a]], &mut gate.whitened);
        Some((gate.whitened.norm_squared(), gate.threshold))
    }

    /// Forms the innovation `ν = y − x[rows]`, `H P` and `S = H P Hᵀ + R`
    /// from [`Self::prior`], factors `S = L Lᵀ` in place and whitens
    /// `L⁻¹ ν`; false if `S` is not positive definite.
    fn factor_innovation(&mut self, y: &[f64]) -> bool {
        let n = self.prior.nrows();
        for (a, &i) in self.measured.iter().enumerate() {
            self.innovation[a] = y[a] - self.x[i];
            for j in 0..n {
                self.hp[(a, j)] = self.prior[(i, j)];
            }
            for (b, &k) in self.measured.iter().enumerate() {
                self.s[(a, b)] = self.prior[(i, k)];
            }
            self.s[(a, a)] += self.r[a];
        }
        if !cholesky_in_place(&mut self.s) {
            return false;
        }
        // ε = |L⁻¹ ν|².
        forward_substitute(&self.s, |a| self.innovation[a], &mut self.whitened);
        true
    }

    /// [`Ekf::predict`] with the input applied since the last measurement,
    /// then [`Ekf::update`] with the new one. The measurement is checked
    /// first, so that a bad one changes nothing (not even the prediction).
    ///
    /// # Errors
    /// As the two.
    pub fn step(&mut self, u: &SVector<f64, NU>, h: f64, y: &[f64]) -> Result<(), EstimateError> {
        if y.len() != self.measured.len() {
            return Err(EstimateError::Measurement(ModelError::Dimension {
                what: "measurement",
                expected: self.measured.len(),
                got: y.len(),
            }));
        }
        if let Some(index) = first_non_finite(y) {
            return Err(EstimateError::Measurement(ModelError::NonFinite {
                what: "measurement",
                index,
                value: y[index],
            }));
        }
        let (x, acting, predicted) = (self.x, self.acting, self.predicted);
        self.saved.copy_from(&self.cov);
        self.predict(u, h)?;
        if let Err(e) = self.update(y) {
            // Undo the prediction, so that a failed step changes nothing.
            self.x = x;
            self.acting = acting;
            self.predicted = predicted;
            self.cov.copy_from(&self.saved);
            return Err(e);
        }
        Ok(())
    }

    /// The estimated state.
    #[must_use]
    pub fn state(&self) -> &SVector<f64, NX> {
        &self.x
    }

    /// All parameters, the estimated ones at their estimates: what the
    /// controller's OCP should use.
    #[must_use]
    pub fn parameters(&self) -> &SVector<f64, NP> {
        &self.p
    }

    /// The indices of the estimated parameters.
    #[must_use]
    pub fn estimated(&self) -> &[usize] {
        &self.estimated
    }

    /// The standard deviation of estimated parameter number `c` (in the
    /// order of [`EkfSettings::estimated`]); `None` if there is no such
    /// parameter.
    #[must_use]
    pub fn parameter_std(&self, c: usize) -> Option<f64> {
        (c < self.estimated.len()).then(|| self.cov[(NX + c, NX + c)].sqrt())
    }

    /// The covariance of `[x; d]`.
    #[must_use]
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.cov
    }

    /// The innovation `y − x[rows]` of the last update that formed one (one
    /// whose algebra then failed included).
    #[must_use]
    pub fn innovation(&self) -> &DVector<f64> {
        &self.innovation
    }

    /// The normalised innovation squared `νᵀ S⁻¹ ν` of the last successful
    /// update over all measured rows, before the [`InnovationGate`] (whose
    /// test may use fewer rows); 0 before the first.
    #[must_use]
    pub fn normalised_innovation_squared(&self) -> f64 {
        self.nis
    }

    /// How many successful updates opened the [`InnovationGate`].
    #[must_use]
    pub fn gate_openings(&self) -> usize {
        self.gate_openings
    }
}

/// `out = a b`. Plain loops: nalgebra's `gemm` on dynamic matrices goes
/// through `matrixmultiply`, which allocates a packing buffer per call (the
/// allocation test counted one per filter step), and the matrices here are
/// small (`NX + nd` square).
fn gemm_into(out: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    out.fill(0.0);
    for j in 0..b.ncols() {
        for k in 0..a.ncols() {
            let bkj = b[(k, j)];
            if bkj != 0.0 {
                for i in 0..a.nrows() {
                    out[(i, j)] += a[(i, k)] * bkj;
                }
            }
        }
    }
}

/// `out = alpha aᵀ b + beta out`, column dot products (contiguous in
/// column-major storage).
fn gemm_tr_into(out: &mut DMatrix<f64>, alpha: f64, a: &DMatrix<f64>, b: &DMatrix<f64>, beta: f64) {
    for j in 0..b.ncols() {
        for i in 0..a.ncols() {
            let dot = a.column(i).dot(&b.column(j));
            out[(i, j)] = alpha * dot + if beta == 0.0 { 0.0 } else { beta * out[(i, j)] };
        }
    }
}

fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// Overwrites the lower triangle of the symmetric `s` with its Cholesky
/// factor `L`; false if `s` is not (numerically) positive definite.
/// Hand-written because nalgebra's `Cholesky` takes the matrix by value,
/// which would need a fresh buffer on every update.
fn cholesky_in_place(s: &mut DMatrix<f64>) -> bool {
    let n = s.nrows();
    for j in 0..n {
        let mut d = s[(j, j)];
        for k in 0..j {
            d -= s[(j, k)] * s[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        s[(j, j)] = d;
        for i in (j + 1)..n {
            let mut v = s[(i, j)];
            for k in 0..j {
                v -= s[(i, k)] * s[(j, k)];
            }
            s[(i, j)] = v / d;
        }
    }
    true
}

/// `out = L⁻¹ b`, `L` the lower triangle of `l` and `b(i)` the entries of
/// the right-hand side.
fn forward_substitute(l: &DMatrix<f64>, b: impl Fn(usize) -> f64, out: &mut DVector<f64>) {
    for i in 0..out.len() {
        let mut v = b(i);
        for k in 0..i {
            v -= l[(i, k)] * out[k];
        }
        out[i] = v / l[(i, i)];
    }
}

/// Solves `L Lᵀ X = B` in place of `B` (every column), `L` the lower
/// triangle of `l`.
fn cholesky_solve_in_place(l: &DMatrix<f64>, b: &mut DMatrix<f64>) {
    let n = l.nrows();
    for c in 0..b.ncols() {
        for i in 0..n {
            let mut v = b[(i, c)];
            for k in 0..i {
                v -= l[(i, k)] * b[(k, c)];
            }
            b[(i, c)] = v / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut v = b[(i, c)];
            for k in (i + 1)..n {
                v -= l[(k, i)] * b[(k, c)];
            }
            b[(i, c)] = v / l[(i, i)];
        }
    }
}
