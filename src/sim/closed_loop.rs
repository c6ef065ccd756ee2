//! The closed loop of the benchmark (`[closed_loop]` of the toml, as the
//! acados anchor's `closed_loop.py` runs it):
//!
//! * the OCP at time `t` gets `x̂ =` the plant state, stage `k` reference at
//!   `t + k h` (at `t + h_0 + ... + h_{k-1}` on a non-uniform grid):
//!   `yref_k = [r_des, v_des, q_des, 0, 0, 0, m g, 0, 0, 0]`,
//!   terminal `[r_des(t + N h); q_des]`; with the estimator, the thrust and
//!   attitude references are instead the hover that balances the current
//!   estimate of the external force ([`disturbed_hover`]: the estimated
//!   thrust, and `q_des` tilted onto it), computed after the filter's
//!   update of the same step;
//! * the warm start is the previous solution shifted by the control period
//!   ([`Solver::shift`](kestrel::sqp::Solver::shift)); the first guess is hover
//!   at the start point;
//! * RTI: [`prepare`](kestrel::sqp::Solver::prepare) then
//!   [`feedback`](kestrel::sqp::Solver::feedback) each step; SQP:
//!   [`solve`](kestrel::sqp::Solver::solve) to the spec's tolerance;
//! * `u_0`, clipped to the input box, is held for one control period;
//! * a scenario's faults are injected ([`crate::sim::faults`]): a period
//!   without a valid solution flies the last valid plan, then hover;
//! * with [`ClosedLoopConfig::recorder`], each failed, non-converged or
//!   budget-capped solve is written as a replayable instance file
//!   ([`crate::sim::recorder`]).
//! * with a reference governor ([`ClosedLoopConfig::governor`],
//!   [`crate::sim::governor`]) the reference is sampled at the governed clock
//!   instead of `t`, and the run lasts until that clock reaches the
//!   scenario's duration (at most `max_stretch` times as long).

use std::time::Instant;

use kestrel::nalgebra::{Matrix4, Vector3, Vector4};

use crate::benchmark::{
    ConstrainedOcpConfig, QuadrotorOcpConfig, align_attitude, benchmark_references, disturbed_hover,
    normalise_attitude, reference_point, reference_signal, tilt_then,
};
use crate::models::quadrotor;
use crate::sim::SimError;
use crate::sim::estimator::{
    ESTIMATED, EstimatorKind, deliverable_input, driven, ground_contact, held_in_contact, parameter_walk, quadrotor_ekf,
};
use crate::sim::faults::{Delivery, Fallback, FaultInjector, FaultKind, RotorFault};
use crate::sim::governor::{Governor, GovernorSettings, PlanStress};
use crate::sim::plant::{Input, Plant, Rk4Plant, State, rest_state, tilt_cosine};
use crate::sim::recorder::{Recorder, RecorderStats, StepOutcome};
use crate::sim::scenario::Scenario;
use crate::spec::BenchmarkSpec;
use crate::trajectory::{PathCurve, Trajectory};
use kestrel::control::{ControlError, Controller, ControllerSettings, Mode};
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{SqpSettings, SqpStatus};
use serde::Serialize;

/// How the controller solves each OCP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SolverMode {
    /// Gauss-Newton SQP to the spec's tolerance (acados `SQP`).
    Sqp,
    /// One Gauss-Newton iteration per step, split into preparation and
    /// feedback (acados `SQP_RTI`).
    Rti,
}

impl SolverMode {
    /// `sqp` or `rti`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Sqp => "sqp",
            Self::Rti => "rti",
        }
    }
}

impl core::fmt::Display for SolverMode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything the closed loop needs besides the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopConfig {
    /// SQP or RTI.
    pub mode: SolverMode,
    /// The OCP (horizon, step, weights, bounds, nominal parameters).
    pub ocp: QuadrotorOcpConfig,
    /// Controller period (s); the input is held in between.
    pub control_period: f64,
    /// Plant integration step (s).
    pub plant_step: f64,
    /// KKT tolerance of SQP mode.
    pub sqp_tol: f64,
    /// Iteration limit of SQP mode.
    pub sqp_max_iter: usize,
    /// Wall-clock budget of one SQP solve (`None`: none); a step that
    /// spends it flies its best iterate and counts as time-limited.
    pub sqp_time_limit: Option<std::time::Duration>,
    /// SQP with the backtracking line search instead of full steps (the
    /// benchmark's acados SQP takes full steps). A solve stopped early by
    /// `sqp_max_iter` or `sqp_time_limit` then flies an iterate whose merit
    /// went down at every iteration, not a full-step one that may have gone
    /// the wrong way.
    pub sqp_line_search: bool,
    /// Levenberg-Marquardt damping of the QP steps, both modes
    /// ([`SqpSettings::levenberg_marquardt`]; 0, the benchmark's: off).
    pub levenberg_marquardt: f64,
    /// Position error (m) above which the run counts as lost.
    pub loss_threshold: f64,
    /// Position error (m) at which the run is stopped as diverged.
    pub divergence_threshold: f64,
    /// Inverse mixer `u -> [F1..F4]` (for the log).
    pub inverse_mixer: Matrix4<f64>,
    /// Largest thrust of one rotor (N).
    pub f_max: f64,
    /// Most control steps one run may have (the log holds every one):
    /// [`DEFAULT_MAX_STEPS`], one hour at 100 Hz.
    pub max_steps: usize,
    /// Whether the disturbance is estimated and fed to the OCP.
    pub estimator: EstimatorKind,
    /// The first-order motor lag (s) the estimator assumes between the
    /// command and the thrust (`None`: the scenario's
    /// [`RunSettings::motor_time_constant`](crate::sim::scenario::RunSettings),
    /// else none).
    pub motor_time_constant: Option<f64>,
    /// The estimator's innovation gate (`None`: the scenario's
    /// [`RunSettings::estimator_gate`](crate::sim::scenario::RunSettings),
    /// else none), see [`quadrotor_ekf`].
    pub estimator_gate: Option<f64>,
    /// The constrained variant, when the solver's OCP is it: each step's plan
    /// is then checked for active rows and soft violations ([`RunLog::constraints`]).
    pub constrained: Option<crate::benchmark::ConstrainedOcpConfig>,
    /// The flight recorder of failing steps (`None`: off).
    pub recorder: Option<crate::sim::recorder::RecorderConfig>,
    /// The reference governor, when the reference clock may slow down
    /// ([`crate::sim::governor`]); `None`: the reference runs on real time.
    pub governor: Option<GovernorSettings>,
}

/// Default [`ClosedLoopConfig::max_steps`]: one hour at 100 Hz, about 150 MB
/// of log.
pub const DEFAULT_MAX_STEPS: usize = 360_000;
/// Most plant integration steps per control period: beyond it a run takes
/// hours per simulated second (e.g. a 1e-10 s plant step).
pub const MAX_PLANT_STEPS_PER_CONTROL: usize = 10_000;

/// Checks the rule that a tilt limit (`tilt_max_deg`) needs the constrained
/// OCP (`constrained`): the nominal OCP has no tilt row, so the limit would
/// be ignored without a word. `track`, `wind-sweep` and
/// [`crate::sweep::fly_one`] all ask here, so the rule and its message are
/// in one place.
///
/// # Errors
/// The message naming both flags, when a limit is given without the
/// constrained OCP.
pub fn check_tilt_limit(constrained: bool, tilt_max_deg: Option<f64>) -> Result<(), String> {
    if tilt_max_deg.is_some() && !constrained {
        return Err("a tilt limit (--tilt-max-deg, or a scenario file's tilt_max_deg) needs the constrained OCP \
             (--ocp constrained, or ocp = \"constrained\")"
            .into());
    }
    Ok(())
}

impl ClosedLoopConfig {
    /// Flies the OCP on the non-uniform grid `steps` (one length per stage,
    /// s) instead of the spec's; call it before [`Self::use_constrained`],
    /// which builds on this config's OCP. The grid is checked when the OCP
    /// is built.
    pub fn use_grid(&mut self, steps: &[f64]) {
        (self.ocp.horizon, self.ocp.steps) = (steps.len(), Some(steps.to_vec()));
    }

    /// Flies the constrained OCP of `spec` around this config's OCP, with
    /// `tilt_max_deg` as the tilt limit instead of the spec's when given.
    ///
    /// # Errors
    /// The constrained spec's error, or the tilt limit's.
    pub fn use_constrained(&mut self, spec: &BenchmarkSpec, tilt_max_deg: Option<f64>) -> Result<(), String> {
        let mut constrained = ConstrainedOcpConfig { base: self.ocp.clone(), ..ConstrainedOcpConfig::from_spec(spec)? };
        if let Some(deg) = tilt_max_deg {
            constrained = constrained.with_tilt_max_deg(deg).map_err(|e| e.to_string())?;
        }
        self.constrained = Some(constrained);
        Ok(())
    }

    /// The OCP this config flies: the constrained one when set, else the
    /// nominal one.
    ///
    /// # Errors
    /// The OCP's construction error, as text.
    pub fn build_ocp(&self) -> Result<quadrotor::Ocp, String> {
        match &self.constrained {
            None => self.ocp.build(),
            Some(constrained) => constrained.build(),
        }
        .map_err(|e| e.to_string())
    }

    /// The benchmark's closed loop: the OCP, timing and SQP settings of
    /// `spec`, loss at 0.5 m (the anchor's), divergence at 20 m.
    #[must_use]
    pub fn from_spec(spec: &BenchmarkSpec, mode: SolverMode) -> Self {
        let loss_threshold = spec.wind().map_or(0.5, |w| w.loss_threshold);
        Self {
            mode,
            ocp: QuadrotorOcpConfig::from_spec(spec),
            control_period: spec.closed_loop.control_period,
            plant_step: spec.closed_loop.plant_step,
            sqp_tol: spec.solver.sqp_tol,
            sqp_max_iter: spec.solver.sqp_max_iter,
            sqp_time_limit: None,
            sqp_line_search: false,
            levenberg_marquardt: 0.0,
            loss_threshold,
            divergence_threshold: 20.0,
            inverse_mixer: spec.vehicle.inverse_mixer(),
            f_max: spec.vehicle.f_max(),
            max_steps: DEFAULT_MAX_STEPS,
            estimator: EstimatorKind::None,
            motor_time_constant: None,
            estimator_gate: None,
            constrained: None,
            recorder: None,
            governor: None,
        }
    }

    /// The number of control steps in `duration`, after checking what would
    /// otherwise exhaust memory or time: a positive, finite control period
    /// and plant step, at most [`MAX_PLANT_STEPS_PER_CONTROL`] plant steps
    /// per control period, at least one and at most
    /// [`ClosedLoopConfig::max_steps`] control steps.
    ///
    /// # Errors
    /// [`SimError::Config`] saying which limit, before anything is allocated.
    pub fn control_steps(&self, duration: f64) -> Result<usize, SimError> {
        let (dt, plant_step) = (self.control_period, self.plant_step);
        let bad = |message: String| Err(SimError::Config(message));
        if !(dt.is_finite() && dt > 0.0) {
            return bad(format!("control_period must be positive and finite, got {dt}"));
        }
        if !(plant_step.is_finite() && plant_step > 0.0) {
            return bad(format!("plant_step must be positive and finite, got {plant_step}"));
        }
        if dt / plant_step > MAX_PLANT_STEPS_PER_CONTROL as f64 {
            return bad(format!(
                "control_period / plant_step = {:.3e}: more than {MAX_PLANT_STEPS_PER_CONTROL} plant steps per control period",
                dt / plant_step
            ));
        }
        if !(duration.is_finite() && duration >= 0.0) {
            return bad(format!("duration must be finite and not negative, got {duration}"));
        }
        let steps = (duration / dt).round();
        if steps < 1.0 {
            return bad(format!("duration {duration} s is shorter than one control period ({dt} s): nothing to fly"));
        }
        if steps > self.max_steps as f64 {
            return bad(format!(
                "duration {duration} s is {steps:.3e} control steps, more than the limit of {} (ClosedLoopConfig::max_steps)",
                self.max_steps
            ));
        }
        // In range: `steps` is a whole number in 1..=max_steps.
        Ok(steps as usize)
    }

    /// Solver settings for [`ClosedLoopConfig::mode`].
    #[must_use]
    pub fn sqp_settings(&self) -> SqpSettings {
        // Full steps unless asked, as the benchmark's acados SQP (FIXED_STEP):
        // every solve is warm-started from the shifted plan.
        SqpSettings {
            max_iter: self.sqp_max_iter,
            time_limit: self.sqp_time_limit,
            line_search: self.sqp_line_search,
            levenberg_marquardt: self.levenberg_marquardt,
            ..SqpSettings::default()
        }
        .with_tolerance(self.sqp_tol)
    }

    /// A quadrotor solver with the Riccati QP engine (the default) for this
    /// configuration, with the engine's real-time tolerances
    /// ([`RiccatiSettings::realtime`]).
    ///
    /// # Errors
    /// [`SimError::Controller`] if the OCP or the solver cannot be built.
    pub fn riccati_solver(&self) -> Result<quadrotor::Solver, SimError> {
        let ocp = self.ocp.build().map_err(|e| SimError::Controller(e.to_string()))?;
        quadrotor::Solver::with_riccati_settings(ocp, self.sqp_settings(), RiccatiSettings::realtime())
            .map_err(|e| SimError::Controller(e.to_string()))
    }

    /// A quadrotor solver with the Clarabel QP engine for this configuration.
    ///
    /// # Errors
    /// [`SimError::Controller`] if the OCP or the solver cannot be built.
    pub fn clarabel_solver(&self) -> Result<quadrotor::Solver, SimError> {
        let ocp = self.ocp.build().map_err(|e| SimError::Controller(e.to_string()))?;
        quadrotor::Solver::with_clarabel(ocp, self.sqp_settings()).map_err(|e| SimError::Controller(e.to_string()))
    }
}

/// The plant and the reference at one control instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// Plant state.
    pub x: State,
    /// Reference position.
    pub r_ref: Vector3<f64>,
    /// Reference velocity.
    pub v_ref: Vector3<f64>,
    /// Reference attitude `(qw, qx, qy, qz)`.
    pub q_ref: Vector4<f64>,
    /// The reference's clock: the time of the trajectory the reference is
    /// sampled at (`t` unless a governor slowed it).
    pub s: f64,
    /// The rate of the reference's clock, `ds/dt` (1 unless a governor
    /// slowed it); `v_ref` is scaled by it.
    pub s_rate: f64,
}

impl Sample {
    /// `r - r_des`.
    #[must_use]
    pub fn position_error(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(quadrotor::state::PX) - self.r_ref
    }
}

/// How the controller's call ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// SQP converged.
    Converged,
    /// SQP stopped at its iteration limit.
    MaxIterations,
    /// SQP stopped when its time budget was spent.
    TimeLimit,
    /// One RTI iteration.
    RtiStep,
    /// The solver returned an error, or the measured state was rejected
    /// (a quaternion far from unit length, or an injected fault:
    /// [`StepRecord::fault`]) and not handed to the solver; the fallback was
    /// applied ([`StepRecord::fallback`]: the shifted plan's `u_0`, or hover
    /// if that is not finite or the outage is long).
    Failed,
}

/// What happened in one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    /// Input applied for this control period (after clipping to the box).
    pub u: Input,
    /// Rotor thrusts of `u` through the inverse mixer (N).
    pub rotor: Vector4<f64>,
    /// Controller time for the step (ms, wall clock around the solver calls).
    pub solve_ms: f64,
    /// RTI preparation (ms); 0 in SQP mode.
    pub prepare_ms: f64,
    /// RTI feedback (ms); 0 in SQP mode.
    pub feedback_ms: f64,
    /// SQP iterations (QPs).
    pub sqp_iterations: usize,
    /// QP interior-point iterations, summed.
    pub qp_iterations: usize,
    /// Factorisations in the RTI feedback (0 when the hot start needed
    /// none); 0 in SQP mode.
    pub feedback_factorizations: usize,
    /// How the solver call ended.
    pub status: StepStatus,
    /// Each input at (within 1e-6 of its range of) a bound.
    pub saturated: [bool; quadrotor::NU],
    /// External force on the plant at the start of the step (N).
    pub f_ext: Vector3<f64>,
    /// The estimator's `[f_ext; tau_ext]` (N, N m) that this step's OCP
    /// used, if the run has an estimator.
    pub estimate: Option<[f64; 6]>,
    /// The fault injected in this period, if any ([`crate::sim::faults`]).
    pub fault: Option<FaultKind>,
    /// The fallback applied when the period had no valid solution.
    pub fallback: Option<Fallback>,
}

/// The record of one closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLog {
    /// Scenario name.
    pub scenario: String,
    /// Solver mode.
    pub mode: SolverMode,
    /// Plant name.
    pub plant: String,
    /// QP engine name.
    pub qp_engine: String,
    /// Control period (s).
    pub control_period: f64,
    /// Input bounds.
    pub lbu: [f64; quadrotor::NU],
    /// Input bounds.
    pub ubu: [f64; quadrotor::NU],
    /// Largest rotor thrust (N).
    pub f_max: f64,
    /// Position error (m) counted as lost.
    pub loss_threshold: f64,
    /// Wind magnitude in `m g`, for wind scenarios.
    pub wind_fraction: Option<f64>,
    /// Plant state and reference at `t = i * control_period`, `i = 0..=M`
    /// (fewer if the run diverged).
    pub samples: Vec<Sample>,
    /// Control step `i` acts between samples `i` and `i + 1`.
    pub steps: Vec<StepRecord>,
    /// The run was stopped: error above the divergence threshold or a
    /// non-finite state.
    pub diverged: bool,
    /// `(step, error text)` of each failed step, in step order (the first
    /// [`MAX_KEPT_ERRORS`]; [`StepStatus::Failed`] counts them all).
    pub errors: Vec<(usize, String)>,
    /// The disturbance estimator of the run.
    pub estimator: EstimatorKind,
    /// Estimator calls that were rejected (a bad measurement or a failed
    /// prediction); the OCP kept the last estimate then.
    pub estimator_rejections: usize,
    /// How often the estimator's innovation gate opened, when it had one.
    pub estimator_gate_openings: Option<usize>,
    /// Measurements whose quaternion came in the other hemisphere than the
    /// last one (`-q` for `q`) and was flipped back before the filter and
    /// the OCP saw it ([`align_attitude`]).
    pub attitude_flips: usize,
    /// How often the constrained variant's rows were active in the plans,
    /// when the run flew it ([`ClosedLoopConfig::constrained`]).
    pub constraints: Option<ConstraintActivity>,
    /// The plant fault of the scenario, if any.
    pub rotor_fault: Option<RotorFault>,
    /// What the flight recorder wrote, when it was on.
    pub recorder: Option<RecorderStats>,
    /// Distance of each sample's position to the nearest point of the whole
    /// path curve (m), whatever the time ([`PathCurve`]); NaN for a
    /// non-finite state.
    pub path_distance: Vec<f64>,
    /// What the reference governor did, when the run had one.
    pub governor: Option<GovernorRecord>,
}

/// The reference governor over a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GovernorRecord {
    /// Its tuning.
    pub settings: GovernorSettings,
    /// The scenario's duration (s): where the governed clock has to get.
    pub nominal_duration: f64,
    /// Real time (s) at which the governed clock reached it, if it did.
    pub completed_at: Option<f64>,
    /// The longest the run could last (s): `max_stretch` times the duration.
    pub cap: f64,
}

/// The constrained variant's rows over a run: steps whose plan had each kind
/// of row at its bound, and the largest soft violation of any plan.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ConstraintActivity {
    /// Largest violation of a soft row (floor in m, tilt row in its unit).
    pub largest_soft_violation: f64,
    /// Steps with a soft row violated (beyond the tolerance).
    pub soft_violated_steps: usize,
    /// Steps with a rotor at zero or full thrust somewhere in the plan.
    pub rotor_active_steps: usize,
    /// Steps with the tilt limit active somewhere in the plan.
    pub tilt_active_steps: usize,
    /// Steps with the floor active somewhere in the plan.
    pub floor_active_steps: usize,
}

/// Most error texts one [`RunLog`] keeps.
pub const MAX_KEPT_ERRORS: usize = 10_000;

/// Flies `scenario` on the `rk4` plant with the default (Riccati) solver.
///
/// # Errors
/// As [`fly`].
pub fn fly_rk4(
    config: &ClosedLoopConfig,
    scenario: &Scenario,
    on_step: impl FnMut(usize, usize),
) -> Result<RunLog, SimError> {
    let solver = config.riccati_solver()?;
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start())?;
    fly(config, scenario, solver, &mut plant, on_step)
}

/// Flies `scenario` with `solver` (any QP engine, its OCP built from
/// `config.ocp`) on `plant`, which must start at the trajectory's start.
/// The solver runs inside the runtime's [`Controller`] (cold start, shift,
/// clipping, fallback) with the references filled by name.
/// `on_step(i, m)` is called after each of the `m` control steps.
///
/// Each measured state's attitude is checked before the controller sees it
/// ([`normalise_attitude`]): a quaternion within tolerance of unit length is
/// normalised, a farther one fails the step.
///
/// # Errors
/// [`SimError::Config`] for inconsistent timing, an OCP horizon that does
/// not match, or a plant that does not start in a valid attitude;
/// [`SimError::Plant`] if the plant fails. A failing step (solver error or
/// rejected measurement) does not stop the run: it is recorded as
/// [`StepStatus::Failed`], with its message in [`RunLog::errors`].
pub fn fly(
    config: &ClosedLoopConfig,
    scenario: &Scenario,
    solver: quadrotor::Solver,
    plant: &mut dyn Plant,
    mut on_step: impl FnMut(usize, usize),
) -> Result<RunLog, SimError> {
    let dt = config.control_period;
    let clock = NodeClock::new(solver.ocp(), dt);
    let m = config.control_steps(scenario.duration)?;
    let mut governor = config.governor.map(Governor::new);
    let m_cap = governed_step_cap(config, m)?;
    let time_at = |i: usize, k: usize| clock.at(i, k);

    let traj = &scenario.trajectory;
    let hover = Input::from(config.ocp.hover_input());
    let (lbu, ubu) = (config.ocp.lbu, config.ocp.ubu);
    let x_start = plant.state();
    // A plant must start in a valid attitude (unit quaternion); the copy is
    // only checked.
    let mut checked = x_start;
    normalise_attitude(checked.as_mut_slice()).map_err(|e| SimError::Config(e.describe("the initial plant state")))?;
    let mode = match config.mode {
        SolverMode::Rti => Mode::Rti,
        SolverMode::Sqp => Mode::Sqp,
    };
    let controller_error = |e: ControlError| SimError::Controller(e.to_string());
    let qp_engine = solver.engine_name().to_owned();
    let mut controller = Controller::new(solver, ControllerSettings { mode, control_period: dt, safe_input: hover })
        .map_err(controller_error)?;
    controller.reset(&rest_state(&x_start.fixed_rows::<3>(0).into_owned()), &hover).map_err(controller_error)?;
    let mut references = benchmark_references(hover[quadrotor::input::FZ]).map_err(controller_error)?;
    let (mass, gravity) = (config.ocp.params[quadrotor::param::MASS], config.ocp.params[quadrotor::param::GRAVITY]);

    let mut samples = Vec::with_capacity(m_cap + 1);
    let mut steps = Vec::with_capacity(m_cap);
    let sample_at = |i: usize, x: State, governor: Option<&Governor>| {
        let t = time_at(i, 0);
        let (s, s_rate) = governor.map_or((t, 1.0), |g| (g.clock(t), g.rate()));
        let (r_ref, v_ref, q_ref) = reference_point(traj, s);
        Sample { t, x, r_ref, v_ref: v_ref * s_rate, q_ref, s, s_rate }
    };
    samples.push(sample_at(0, x_start, governor.as_ref()));
    let mut completed_at = None;
    let base_signal = reference_signal(traj);
    let mut diverged = false;
    let mut errors = Vec::new();
    // The estimator sees the same measurement as the controller and the
    // input held over the last period; it starts at the initial state with
    // the OCP's nominal parameters (no disturbance).
    let estimator_lag = config.motor_time_constant.or(scenario.settings.motor_time_constant);
    let estimator_gate = config.estimator_gate.or(scenario.settings.estimator_gate);
    let mut ekf = match config.estimator {
        EstimatorKind::None | EstimatorKind::Truth => None,
        EstimatorKind::Ekf => Some(
            quadrotor_ekf(&checked, &config.ocp.params.into(), estimator_lag, estimator_gate, &hover)
                .map_err(|e| SimError::Controller(e.to_string()))?,
        ),
    };
    // The physics plant has a ground; its footprint is its collider's.
    let ground_footprint = (scenario.plant == crate::sim::PlantKind::Physics).then(|| {
        let [hx, hy, _] = crate::sim::PhysicsSettings::default().half_extents;
        hx.max(hy)
    });
    let mut u_prev: Option<Input> = None;
    // The physics plant's rotors clip their thrust, and the filter predicts
    // with what they deliver (`deliverable_input`); the RK4 plant applies
    // the command as it is.
    let rotor_mixer = match scenario.plant {
        crate::sim::PlantKind::Physics => Some(config.inverse_mixer.try_inverse().ok_or_else(|| {
            SimError::Config("the vehicle's mixer is singular (arm length or drag ratio zero)".into())
        })?),
        crate::sim::PlantKind::Rk4 => None,
    };
    // The last measured attitude, whose hemisphere the next one is put in.
    let (mut last_attitude, mut attitude_flips): (Option<[f64; 4]>, usize) = (None, 0);
    let mut estimator_rejections = 0;
    let mut activity = config.constrained.as_ref().map(|_| ConstraintActivity::default());

    let faults = scenario.faults.as_ref();
    let mut injector = FaultInjector::new(faults, dt, m_cap).map_err(|e| SimError::Config(e.to_string()))?;
    let rotor_fault = faults.and_then(|f| f.rotor);
    let mut rotor_applied = false;
    let mut recorder = config.recorder.clone().map(|r| Recorder::new(r, controller.solver().ocp().horizon()));
    let solve_mode =
        if config.mode == SolverMode::Rti { crate::instance::SolveMode::Rti } else { crate::instance::SolveMode::Sqp };

    for i in 0..m_cap {
        if let Some(r) = rotor_fault.filter(|r| !rotor_applied && time_at(i, 0) >= r.from - 1e-9) {
            plant.limit_rotor(r.rotor, r.fraction)?;
            rotor_applied = true;
        }
        // The sensor is read every period, so that a plant's noise sequence
        // does not depend on the faults.
        let reading = plant.measurement();
        let (mut x, fault) = match injector.deliver(i, reading, plant.time()) {
            Delivery::Measurement(x, stamp) => (x, injector.check(&x, stamp)),
            Delivery::Dropped => (reading, Some(FaultKind::DroppedPeriod)),
        };
        // A stale measurement or a dropped period is not solved; a NaN goes
        // to the controller, which rejects it with a typed error.
        let skip = matches!(fault, Some(FaultKind::StaleMeasurement | FaultKind::DroppedPeriod));
        // Within tolerance (e.g. a sensor's round-off) the quaternion is
        // normalised; farther, the step fails before the solver sees it.
        let measured = normalise_attitude(x.as_mut_slice());
        if measured.is_ok() && fault.is_none() {
            attitude_flips += usize::from(align_attitude(x.as_mut_slice(), &mut last_attitude));
        }
        let ocp = controller.begin_step().map_err(controller_error)?;
        let estimate = match ekf.as_mut() {
            None if config.estimator == EstimatorKind::Truth => {
                let f = scenario.disturbance.force(plant.time());
                let mut p = config.ocp.params;
                use quadrotor::param::{FEXT_X, FEXT_Y, FEXT_Z};
                (p[FEXT_X], p[FEXT_Y], p[FEXT_Z]) = (f.x, f.y, f.z);
                ocp.set_all_parameters(p.as_slice()).map_err(|e| SimError::Controller(e.to_string()))?;
                Some(ESTIMATED.map(|j| p[j]))
            }
            None => None,
            Some(ekf) => {
                // A rejected call leaves the filter as it was: the OCP keeps
                // the last estimate.
                if let Some(u) = &u_prev {
                    let delivered = rotor_mixer
                        .map_or(*u, |mixer| deliverable_input(u, &mixer, &config.inverse_mixer, config.f_max));
                    estimator_rejections += usize::from(ekf.predict(&delivered, dt).is_err());
                }
                if fault.is_some() {
                    // No new measurement: the filter only predicts (the fault is counted as such).
                } else if measured.is_ok() {
                    // A ground the model does not have: hold the disturbance while touching it.
                    if let Some(half_width) = ground_footprint {
                        let contact = ground_contact(&x, half_width);
                        // `ekf.state()` is the prediction, before this update.
                        let held = held_in_contact(contact, driven(&x, ekf.state()), estimator_lag.is_some());
                        estimator_rejections += usize::from(ekf.hold_parameters(&held).is_err());
                        // The contact's forces open the gate at every step;
                        // the force walks fast there (`parameter_walk`).
                        ekf.suspend_innovation_gate(contact);
                        if estimator_gate.is_some() {
                            let walk = parameter_walk(estimator_lag.is_some(), true, contact);
                            estimator_rejections += usize::from(ekf.set_parameter_noise(&walk).is_err());
                        }
                    }
                    estimator_rejections += usize::from(ekf.update(x.as_slice()).is_err());
                } else {
                    estimator_rejections += 1;
                }
                ocp.set_all_parameters(ekf.parameters().as_slice()).map_err(|e| SimError::Controller(e.to_string()))?;
                Some(ESTIMATED.map(|j| ekf.parameters()[j]))
            }
        };
        // The references, after the estimate: with one, the OCP is asked to
        // hold the hover that balances the estimated force (thrust and tilt;
        // with no force exactly the nominal hover), not the level one. Not
        // while the vehicle may touch the ground, where the estimate also
        // carries the contact's forces (with the wind from t = 0 at
        // 1.6 m g that ended 0.9 m off the line instead of on it).
        // Without an estimator the references stay the nominal ones.
        let mut tilt = Vector4::new(1.0, 0.0, 0.0, 0.0);
        if let Some(d) = estimate {
            let on_ground =
                ground_footprint.is_some_and(|half_width| measured.is_ok() && ground_contact(&x, half_width));
            let balance = (!on_ground).then(|| disturbed_hover(mass, gravity, &Vector3::new(d[0], d[1], d[2])));
            let thrust = match balance.flatten() {
                Some((thrust, q)) => {
                    tilt = q;
                    thrust
                }
                None => hover[quadrotor::input::FZ],
            };
            references.set_constant("fz", thrust).map_err(controller_error)?;
        }
        let tilted = |out: &mut [f64]| {
            let q = tilt_then(&tilt, &Vector4::new(out[6], out[7], out[8], out[9]));
            out[6..10].copy_from_slice(q.as_slice());
        };
        match &governor {
            None => references.fill(
                ocp,
                |k| time_at(i, k),
                |s, out: &mut [f64]| {
                    base_signal(s, out);
                    tilted(out);
                },
            ),
            Some(g) => references.fill(
                ocp,
                |k| g.clock_ahead(time_at(i, k), clock.offset(k)),
                |s, out: &mut [f64]| {
                    base_signal(s, out);
                    // The velocity channels, scaled by the clock's rate.
                    out[3..6].iter_mut().for_each(|v| *v *= g.rate());
                    tilted(out);
                },
            ),
        }
        .map_err(controller_error)?;

        if let Some(r) = recorder.as_mut().filter(|_| !skip) {
            r.before_solve(controller.solver_mut());
        }
        let t0 = Instant::now();
        if !skip {
            controller.prepare();
        }
        let prepare_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let control = (!skip).then(|| measured.map(|_| controller.feedback(x.as_slice())));
        let feedback_ms = t1.elapsed().as_secs_f64() * 1e3;
        let (solve_ms, prepare_ms, feedback_ms) = match config.mode {
            SolverMode::Rti => (prepare_ms + feedback_ms, prepare_ms, feedback_ms),
            SolverMode::Sqp => (prepare_ms + feedback_ms, 0.0, 0.0),
        };
        let (u, saturated, status, sqp_iterations, qp_iterations, feedback_factorizations) = match control {
            None => {
                keep_error(&mut errors, i, || match fault {
                    Some(FaultKind::StaleMeasurement) => {
                        "stale measurement (its timestamp repeats the last one): the step not solved".to_owned()
                    }
                    _ => "control period dropped: the step not solved".to_owned(),
                });
                let (u, saturated, _) = controller.fallback();
                (u, saturated, StepStatus::Failed, 0, 0, 0)
            }
            Some(Ok(control)) => {
                // QP iterations of the speculative solve in prepare() count too.
                let prepare_qp_iterations = control.prepared.map_or(0, |r| r.qp_iterations);
                let (status, sqp_iterations, qp_iterations, feedback_factorizations) = match &control.result {
                    Ok(report) => (
                        match report.status {
                            SqpStatus::Converged => StepStatus::Converged,
                            SqpStatus::MaxIterations => StepStatus::MaxIterations,
                            SqpStatus::TimeLimit => StepStatus::TimeLimit,
                            SqpStatus::RtiStep => StepStatus::RtiStep,
                        },
                        report.sqp_iterations,
                        report.qp_iterations + prepare_qp_iterations,
                        if config.mode == SolverMode::Rti { report.qp_factorizations } else { 0 },
                    ),
                    Err(e) => {
                        keep_error(&mut errors, i, || e.to_string());
                        (StepStatus::Failed, 0, 0, 0)
                    }
                };
                // A rejected NaN measurement is a fault, not a solve to replay.
                if let Some(r) = recorder.as_mut().filter(|_| fault.is_none()) {
                    let error = control.result.as_ref().err().map(ToString::to_string);
                    let name = match status {
                        StepStatus::MaxIterations => Some("max_iterations"),
                        StepStatus::TimeLimit => Some("time_limit"),
                        StepStatus::Failed => Some("failed"),
                        _ => None,
                    };
                    let outcome = name.map(|name| StepOutcome {
                        step: i,
                        t: time_at(i, 0),
                        status: name,
                        sqp_iterations,
                        qp_iterations,
                        error: error.as_deref(),
                    });
                    r.after_solve(controller.solver(), solve_mode, config.constrained.as_ref(), x.as_slice(), outcome);
                }
                (control.u, control.saturated, status, sqp_iterations, qp_iterations, feedback_factorizations)
            }
            Some(Err(rejected)) => {
                keep_error(&mut errors, i, || {
                    format!(
                        "{}: the measurement was rejected, the step not solved",
                        rejected.describe("the measured state")
                    )
                });
                let (u, saturated, _) = controller.fallback();
                (u, saturated, StepStatus::Failed, 0, 0, 0)
            }
        };
        if let (Some(c), Some(a)) = (&config.constrained, activity.as_mut()) {
            if status != StepStatus::Failed {
                let plan = c.plan_activity(controller.solver().states(), controller.solver().inputs());
                a.largest_soft_violation = a.largest_soft_violation.max(plan.largest_violation);
                a.soft_violated_steps += usize::from(plan.largest_violation > crate::benchmark::ACTIVE_TOLERANCE);
                a.rotor_active_steps += usize::from(plan.rotor);
                a.tilt_active_steps += usize::from(plan.tilt);
                a.floor_active_steps += usize::from(plan.floor);
            }
        }
        // The outage policy: the last valid plan's next input, hover after
        // `hover_after` periods in a row without a valid solution.
        let fallback = injector.period(status != StepStatus::Failed);
        let (u, saturated) = if fallback == Some(Fallback::Hover) {
            let mut u = hover;
            let (lower, upper) = controller.solver().ocp().input_bounds(0);
            let saturated = kestrel::control::clip_to_bounds(&mut u, lower, upper);
            (u, saturated)
        } else {
            (u, saturated)
        };
        let f_ext = scenario.disturbance.force(plant.time());
        let rotor = config.inverse_mixer * Vector4::from(u);
        steps.push(StepRecord {
            u,
            rotor,
            solve_ms,
            prepare_ms,
            feedback_ms,
            sqp_iterations,
            qp_iterations,
            feedback_factorizations,
            status,
            saturated,
            f_ext,
            estimate,
            fault,
            fallback,
        });
        u_prev = Some(u);

        if let Some(g) = governor.as_mut() {
            let stress = if status == StepStatus::Failed {
                PlanStress::FAILED
            } else {
                let solver = controller.solver();
                let rotors = (&config.inverse_mixer, config.f_max);
                plan_stress(traj, g, solver.states(), solver.inputs(), rotors, |k| (time_at(i, k), clock.offset(k)))
            };
            g.advance(&stress, dt);
        }

        plant.advance(&u, dt, &scenario.disturbance)?;
        let sample = sample_at(i + 1, plant.state(), governor.as_ref());
        let err = sample.position_error().norm();
        // With a governor the run ends when its clock has covered the scenario
        // (with lag 0 at the same step as without one).
        let clock_done = governor.is_some() && sample.s >= (m as f64 - 0.5) * dt;
        samples.push(sample);
        on_step(i + 1, if governor.is_some() { m_cap } else { m });
        if !(err.is_finite() && err <= config.divergence_threshold) {
            diverged = true;
            break;
        }
        if clock_done {
            completed_at = Some(time_at(i + 1, 0));
            break;
        }
    }
    let path = PathCurve::of(traj);
    let path_distance =
        samples.iter().map(|s| path.distance(&s.x.fixed_rows::<3>(quadrotor::state::PX).into_owned())).collect();
    let governor = config.governor.map(|settings| GovernorRecord {
        settings,
        nominal_duration: m as f64 * dt,
        completed_at,
        cap: m_cap as f64 * dt,
    });
    Ok(RunLog {
        scenario: scenario.name.clone(),
        mode: config.mode,
        plant: plant.name().to_owned(),
        qp_engine,
        control_period: dt,
        lbu,
        ubu,
        f_max: config.f_max,
        loss_threshold: config.loss_threshold,
        wind_fraction: scenario.wind_fraction,
        samples,
        steps,
        diverged,
        errors,
        estimator: config.estimator,
        estimator_rejections,
        estimator_gate_openings: ekf.as_ref().filter(|_| estimator_gate.is_some()).map(|e| e.gate_openings()),
        attitude_flips,
        constraints: activity,
        rotor_fault,
        recorder: recorder.map(Recorder::into_stats),
        path_distance,
        governor,
    })
}

/// When each OCP node lies: node `k` of control step `i` is at
/// `i dt + t_k`. The anchor samples the reference on the control grid,
/// `(i + k h/dt) dt`, when `h` is a multiple of `dt`; so does this clock
/// (whenever every node is a whole number of periods from the first), so
/// that the numbers are the same to the bit. Off that grid a uniform grid's
/// node times are `k h`, as the anchor computes them.
#[derive(Debug, Clone)]
pub struct NodeClock {
    dt: f64,
    offsets: Vec<f64>,
    periods: Option<Vec<f64>>,
}

impl NodeClock {
    /// The clock of `ocp`'s grid for the control period `dt`.
    #[must_use]
    pub fn new(ocp: &quadrotor::Ocp, dt: f64) -> Self {
        let n = ocp.horizon();
        let offsets: Vec<f64> = if ocp.is_uniform() {
            (0..=n).map(|k| k as f64 * ocp.step(0)).collect()
        } else {
            // The running sum of the steps, h_0 + ... + h_{k-1}, as `Ocp::node_time`.
            let running = ocp.steps().iter().scan(0.0, |t, h| {
                *t += h;
                Some(*t)
            });
            std::iter::once(0.0).chain(running).collect()
        };
        let periods: Vec<f64> = offsets.iter().map(|t| (t / dt).round()).collect();
        let on_grid = (0..n).all(|k| {
            let h = ocp.step(k);
            let ratio = (h / dt).round();
            ratio >= 1.0 && (ratio * dt - h).abs() < 1e-12 && (periods[k] * dt - offsets[k]).abs() < 1e-9
        });
        Self { dt, offsets, periods: on_grid.then_some(periods) }
    }

    /// The time of node `k` of control step `i` (s).
    #[must_use]
    pub fn at(&self, i: usize, k: usize) -> f64 {
        match &self.periods {
            Some(periods) => (i as f64 + periods[k]) * self.dt,
            None => i as f64 * self.dt + self.offsets[k],
        }
    }

    /// Node `k`'s time from the first node, `t_k` (s).
    #[must_use]
    pub fn offset(&self, k: usize) -> f64 {
        self.offsets[k]
    }
}

/// The most control steps of a run with `m` nominal steps: `m` without a
/// governor, `max_stretch` times as many (within
/// [`ClosedLoopConfig::max_steps`]) with one.
///
/// # Errors
/// [`SimError::Config`] for invalid governor settings.
fn governed_step_cap(config: &ClosedLoopConfig, m: usize) -> Result<usize, SimError> {
    let Some(settings) = &config.governor else { return Ok(m) };
    settings.validate().map_err(SimError::Config)?;
    let cap = (m as f64 * settings.max_stretch).ceil().min(config.max_steps as f64);
    // In range: at most max_steps, a usize.
    Ok((cap as usize).max(m))
}

/// The governor's stress of a plan ([`PlanStress`]): `node(k)` gives node
/// `k`'s real time and its offset from the step's time; `rotors` is the
/// inverse mixer and `F_max`. A NaN anywhere in the plan gives NaN (the
/// worst).
fn plan_stress(
    traj: &Trajectory,
    governor: &Governor,
    states: &[State],
    inputs: &[Input],
    rotors: (&Matrix4<f64>, f64),
    node: impl Fn(usize) -> (f64, f64),
) -> PlanStress {
    let worst = |acc: f64, v: f64| if acc.is_nan() || v.is_nan() { f64::NAN } else { acc.max(v) };
    let mut error = 0.0_f64;
    for (k, x) in states.iter().enumerate() {
        let (t, ahead) = node(k);
        let r_ref = traj.sample(governor.clock_ahead(t, ahead)).r;
        error = worst(error, (x.fixed_rows::<3>(quadrotor::state::PX) - r_ref).norm());
    }
    let (mixer, f_max) = rotors;
    let mut rotor_use = 0.0_f64;
    for u in inputs {
        let f = mixer * Vector4::from(*u);
        rotor_use = worst(rotor_use, f.max() / f_max);
        rotor_use = worst(rotor_use, 1.0 - f.min() / f_max);
    }
    PlanStress { error, rotor_use }
}

/// Keeps the error of step `i` in `errors` unless [`MAX_KEPT_ERRORS`] are
/// kept; the message is made only when kept.
fn keep_error(errors: &mut Vec<(usize, String)>, i: usize, message: impl FnOnce() -> String) {
    if errors.len() < MAX_KEPT_ERRORS {
        errors.push((i, message()));
    }
}

impl RunLog {
    /// Whether the vehicle was ever upside down (`1 − 2 (qx² + qy²) < 0`).
    #[must_use]
    pub fn flipped(&self) -> bool {
        self.samples.iter().any(|s| tilt_cosine(&s.x) < 0.0)
    }
}
