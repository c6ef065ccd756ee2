//! The quadrotor benchmark OCP of `data/benchmark/quadrotor.toml`.
//!
//! Stage output `y = [x; u]` (17), terminal output `y_e = [r; q]` (7),
//! diagonal weights, box bounds on `u`: the problem the acados anchor solves.

use crate::instance::Instance;
use crate::models::quadrotor::{self, Quadrotor};
use crate::spec::BenchmarkSpec;
use kestrel::Model;
use kestrel::control::{ControlError, References};
use kestrel::nalgebra::{Quaternion, Vector3, Vector4};

use crate::trajectory::Trajectory;
use kestrel::ocp::OcpError;

/// Stage cost outputs: all states and inputs.
pub const NY: usize = quadrotor::NX + quadrotor::NU;
/// Terminal cost outputs: position and quaternion.
pub const NY_E: usize = 7;
/// State indices of the terminal output `[r; q]`.
pub const TERMINAL_STATES: [usize; NY_E] = [
    quadrotor::state::PX,
    quadrotor::state::PY,
    quadrotor::state::PZ,
    quadrotor::state::QW,
    quadrotor::state::QX,
    quadrotor::state::QY,
    quadrotor::state::QZ,
];

/// The numbers that define one benchmark OCP.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadrotorOcpConfig {
    /// Horizon N.
    pub horizon: usize,
    /// Shooting interval (s).
    pub step: f64,
    /// A non-uniform grid: the length of each of the `horizon` intervals
    /// (s), in place of `step` ([`quadrotor::Ocp::with_steps`]).
    pub steps: Option<Vec<f64>>,
    /// Stage weight diagonal over `[r, v, q, w, u]`.
    pub w_diag: [f64; NY],
    /// Terminal weight diagonal over `[r, q]`.
    pub w_e_diag: [f64; NY_E],
    /// Input lower bounds.
    pub lbu: [f64; quadrotor::NU],
    /// Input upper bounds.
    pub ubu: [f64; quadrotor::NU],
    /// Model parameters (mass, inertia, gravity, external force).
    pub params: [f64; quadrotor::NP],
}

impl QuadrotorOcpConfig {
    /// The benchmark OCP exactly as `spec` defines it: horizon, step,
    /// weights, rotor-box input bounds, and the vehicle as parameters.
    #[must_use]
    pub fn from_spec(spec: &BenchmarkSpec) -> Self {
        let (lbu, ubu) = spec.vehicle.input_bounds();
        let v = &spec.vehicle;
        let mut params = default_parameters();
        params[quadrotor::param::MASS] = v.mass;
        params[quadrotor::param::IXX] = v.inertia[0];
        params[quadrotor::param::IYY] = v.inertia[1];
        params[quadrotor::param::IZZ] = v.inertia[2];
        params[quadrotor::param::GRAVITY] = v.gravity;
        Self {
            horizon: spec.ocp.horizon_steps,
            step: spec.ocp.step,
            steps: spec.ocp.stage_steps.clone(),
            w_diag: spec.ocp.stage_weight_diag(),
            w_e_diag: spec.ocp.terminal_weight_diag(),
            lbu,
            ubu,
            params,
        }
    }

    /// Builds the OCP (references zero, x̂ zero: set them per solve).
    ///
    /// # Errors
    /// Any [`OcpError`] from the numbers.
    pub fn build(&self) -> Result<quadrotor::Ocp, OcpError> {
        let ocp = quadrotor::Ocp::new(self.horizon, self.step, &self.params, Vec::new(), 0)?;
        let mut ocp = self.with_cost(self.with_grid(ocp)?)?;
        ocp.set_all_input_bounds(&self.lbu, &self.ubu)?;
        Ok(ocp)
    }

    /// `ocp` on this problem's non-uniform grid, if it has one.
    ///
    /// # Errors
    /// An [`OcpError`] for a grid of the wrong length or a bad step.
    pub fn with_grid(&self, ocp: quadrotor::Ocp) -> Result<quadrotor::Ocp, OcpError> {
        match &self.steps {
            Some(steps) => ocp.with_steps(steps),
            None => Ok(ocp),
        }
    }

    /// `ocp` with this problem's cost: the terminal selection and weights
    /// and the stage weights.
    ///
    /// # Errors
    /// An [`OcpError`] for invalid weights.
    pub fn with_cost(&self, mut ocp: quadrotor::Ocp) -> Result<quadrotor::Ocp, OcpError> {
        let mut vx_e = [0.0; NY_E * quadrotor::NX];
        for (row, &state) in TERMINAL_STATES.iter().enumerate() {
            vx_e[state * NY_E + row] = 1.0; // column-major
        }
        let mut w_e = [0.0; NY_E * NY_E];
        for (i, w) in self.w_e_diag.iter().enumerate() {
            w_e[i * NY_E + i] = *w;
        }
        ocp.set_terminal_cost(NY_E, &vx_e, &w_e)?;
        ocp.set_weight_diag(&self.w_diag)?;
        Ok(ocp)
    }

    /// These numbers with the overrides an instance file carries: its
    /// horizon (the number of stage references) and, where given, `step`
    /// (a uniform grid) or `steps` (a non-uniform one), `W_diag`,
    /// `W_e_diag`, `lbu`, `ubu`.
    ///
    /// # Errors
    /// [`OcpError::Dimension`] naming the field of the wrong length.
    pub fn with_instance(mut self, instance: &Instance) -> Result<Self, OcpError> {
        fn fixed<const N: usize>(field: &'static str, values: &[f64]) -> Result<[f64; N], OcpError> {
            values.try_into().map_err(|_| OcpError::Dimension { field, stage: None, expected: N, got: values.len() })
        }
        self.horizon = instance.horizon();
        if let Some(step) = instance.step {
            (self.step, self.steps) = (step, None);
        }
        if let Some(steps) = &instance.steps {
            self.steps = Some(steps.clone());
        }
        if let Some(w) = &instance.w_diag {
            self.w_diag = fixed("W_diag", w)?;
        }
        if let Some(w) = &instance.w_e_diag {
            self.w_e_diag = fixed("W_e_diag", w)?;
        }
        if let Some(b) = &instance.lbu {
            self.lbu = fixed("lbu", b)?;
        }
        if let Some(b) = &instance.ubu {
            self.ubu = fixed("ubu", b)?;
        }
        Ok(self)
    }

    /// The hover input `[m g, 0, 0, 0]` for these parameters.
    #[must_use]
    pub fn hover_input(&self) -> [f64; quadrotor::NU] {
        [self.params[quadrotor::param::MASS] * self.params[quadrotor::param::GRAVITY], 0.0, 0.0, 0.0]
    }
}

/// Default parameters of the generated quadrotor (the toml's vehicle).
#[must_use]
pub fn default_parameters() -> [f64; quadrotor::NP] {
    Quadrotor::DEFAULT_PARAMETERS
}

/// How far `‖q‖` of a given state may be from 1 and still be normalised
/// (with a warning) instead of rejected.
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// What [`normalise_attitude`] found in a quadrotor state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    /// `‖q‖` as given.
    pub norm: f64,
    /// `q` was farther from unit length than round-off and was rescaled.
    pub normalised: bool,
    /// Upside down: `1 − 2 (qx² + qy²) < 0` (tilt above 90 degrees).
    pub upside_down: bool,
}

/// Why [`normalise_attitude`] rejected a quadrotor state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AttitudeError {
    /// Not [`quadrotor::NX`] entries: the length given.
    Length(usize),
    /// `‖q‖` is not finite or farther than [`QUATERNION_TOLERANCE`] from 1
    /// (zero included): the norm.
    Norm(f64),
}

impl AttitudeError {
    /// The message for the state called `what` (`` `x0` ``, "the measured
    /// state").
    #[must_use]
    pub fn describe(self, what: &str) -> String {
        match self {
            Self::Length(n) => format!("{what} has {n} entries, the quadrotor state {}", quadrotor::NX),
            Self::Norm(norm) => format!(
                "the quaternion of {what} has norm {norm}; it must be a unit quaternion (within {QUATERNION_TOLERANCE})"
            ),
        }
    }
}

/// Checks the attitude of a quadrotor state `x` (13 entries) without
/// allocating, for every control step: a quaternion within
/// [`QUATERNION_TOLERANCE`] of unit length (but farther than round-off) is
/// normalised in place; round-off is left as it is (a state read from a
/// file reproduces bit for bit).
///
/// # Errors
/// [`AttitudeError`] for a wrong length or a quaternion farther from unit
/// length (zero and non-finite entries included); `x` is unchanged then.
pub fn normalise_attitude(x: &mut [f64]) -> Result<Attitude, AttitudeError> {
    use quadrotor::state::{QW, QX, QY, QZ};
    if x.len() != quadrotor::NX {
        return Err(AttitudeError::Length(x.len()));
    }
    let norm = x[QW..=QZ].iter().map(|v| v * v).sum::<f64>().sqrt();
    if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(AttitudeError::Norm(norm));
    }
    let normalised = (norm - 1.0).abs() > 1e-12;
    if normalised {
        x[QW..=QZ].iter_mut().for_each(|v| *v /= norm);
    }
    let upside_down = 1.0 - 2.0 * (x[QX] * x[QX] + x[QY] * x[QY]) < 0.0;
    Ok(Attitude { norm, normalised, upside_down })
}

/// Puts the quaternion of the quadrotor state `x` (13 entries) into the
/// hemisphere of the `last` one (`q` and `-q` are the same attitude), then
/// makes it the `last` one: a measurement that flips sign between two
/// control steps (a plant that keeps `qw >= 0` does, whenever the vehicle
/// turns through 180 degrees) would otherwise jump the OCP's initial state
/// away from its warm start, and the filter's innovation with it. Returns
/// whether it flipped `x`; a state of the wrong length is left alone.
/// Allocates nothing.
pub fn align_attitude(x: &mut [f64], last: &mut Option<[f64; 4]>) -> bool {
    use quadrotor::state::{QW, QX, QY, QZ};
    if x.len() != quadrotor::NX {
        return false;
    }
    let flip = last.is_some_and(|q| x[QW..=QZ].iter().zip(q).map(|(a, b)| a * b).sum::<f64>() < 0.0);
    if flip {
        x[QW..=QZ].iter_mut().for_each(|v| *v = -*v);
    }
    *last = Some([x[QW], x[QX], x[QY], x[QZ]]);
    flip
}

/// [`normalise_attitude`] for a state as a user gives it (an instance's
/// `x0`), with a warning for a normalised quaternion and for an upside-down
/// attitude (which is kept).
///
/// # Errors
/// A message for a wrong length, or a quaternion farther from unit length
/// (zero and non-finite entries included).
pub fn check_attitude(x: &mut [f64]) -> Result<Vec<String>, String> {
    let attitude = normalise_attitude(x).map_err(|e| e.describe("`x0`"))?;
    let mut warnings = Vec::new();
    if attitude.normalised {
        warnings.push(format!("the quaternion of `x0` had norm {:.6}; normalised", attitude.norm));
    }
    if attitude.upside_down {
        warnings.push("`x0` is upside down (tilt above 90 degrees)".into());
    }
    Ok(warnings)
}

/// The names of the reference signal: position, velocity and attitude.
pub const REFERENCE_CHANNELS: [&str; 10] = ["px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz"];

/// The benchmark's references by name: stage `y = [x; u]` with position,
/// velocity and attitude from the signal ([`reference_signal`]), zero rates
/// and the hover thrust; terminal `[r; q]` ([`TERMINAL_STATES`]).
///
/// # Errors
/// Only if the model's names changed (a [`ControlError::UnknownName`]).
pub fn benchmark_references(hover_thrust: f64) -> Result<References, ControlError> {
    let terminal = TERMINAL_STATES.map(|i| Quadrotor::STATE_NAMES[i]);
    let mut references = References::for_model::<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        &terminal,
        &REFERENCE_CHANNELS,
    )?;
    references.set_constant("fz", hover_thrust)?;
    Ok(references)
}

/// The reference of the benchmark at time `t`: position and velocity from
/// the trajectory, attitude `(qw, qx, qy, qz)` from its yaw.
#[must_use]
pub fn reference_point(traj: &Trajectory, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector4<f64>) {
    let p = traj.sample(t);
    let half = 0.5 * traj.yaw();
    (p.r, p.v, Vector4::new(half.cos(), 0.0, 0.0, half.sin()))
}

/// [`reference_point`] as the signal of [`References::fill`], in the order
/// of [`REFERENCE_CHANNELS`].
pub fn reference_signal(traj: &Trajectory) -> impl Fn(f64, &mut [f64]) + '_ {
    move |t, out| {
        let (r, v, q) = reference_point(traj, t);
        out[0..3].copy_from_slice(r.as_slice());
        out[3..6].copy_from_slice(v.as_slice());
        out[6..10].copy_from_slice(q.as_slice());
    }
}

/// The hover that holds a vehicle of `mass` (kg) under `gravity` (m/s²)
/// against the constant world force `f_ext` (N) of the model
/// (`v' = −g e3 + R(q) [0, 0, fz] / m + f_ext / m`): the thrust
/// `fz = |m g e3 − f_ext|` and the tilt `q_tilt`, the smallest rotation that
/// turns the body z axis onto `m g e3 − f_ext` (a yaw is composed after it,
/// [`tilt_then`]). For `f_ext = 0` it is exactly `(m g, (1, 0, 0, 0))`.
/// `None` where no upright hover holds the force: the thrust axis would
/// point level or down, or a value is not finite.
#[must_use]
pub fn disturbed_hover(mass: f64, gravity: f64, f_ext: &Vector3<f64>) -> Option<(f64, Vector4<f64>)> {
    let axis = Vector3::new(-f_ext.x, -f_ext.y, mass * gravity - f_ext.z);
    let thrust = axis.norm();
    if !(thrust.is_finite() && axis.z > 0.0) {
        return None;
    }
    if f_ext.x == 0.0 && f_ext.y == 0.0 {
        return Some((axis.z, Vector4::new(1.0, 0.0, 0.0, 0.0)));
    }
    let n = axis / thrust;
    // (1 + e3·n, e3 × n), normalised: half the angle between e3 and n.
    let q = Vector4::new(1.0 + n.z, -n.y, n.x, 0.0);
    Some((thrust, q / q.norm()))
}

/// The attitude `tilt ⊗ q` (Hamilton product, `(qw, qx, qy, qz)`): `q`, then
/// the world-frame `tilt`; for `tilt = (1, 0, 0, 0)` exactly `q`.
#[must_use]
pub fn tilt_then(tilt: &Vector4<f64>, q: &Vector4<f64>) -> Vector4<f64> {
    if *tilt == Vector4::new(1.0, 0.0, 0.0, 0.0) {
        return *q;
    }
    let wxyz = |v: &Vector4<f64>| Quaternion::new(v[0], v[1], v[2], v[3]);
    let p = wxyz(tilt) * wxyz(q);
    Vector4::new(p.w, p.i, p.j, p.k)
}

/// `data/benchmark/constrained.toml`, the constrained variant of the OCP.
const CONSTRAINED_TOML: &str = include_str!("../data/benchmark/constrained.toml");

/// The sections of `constrained.toml` (unknown keys are errors).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ConstrainedSpec {
    inputs: ConstrainedInputs,
    tilt: SoftLimit,
    floor: SoftLimit,
    /// The objective's conventions, stated in comments; no keys are read.
    #[serde(default, rename = "objective")]
    _objective: toml::Table,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ConstrainedInputs {
    per_rotor_thrust: String,
}

/// A soft lower limit: the tilt (`tilt_max_deg`) or the floor (`z_min`).
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SoftLimit {
    tilt_max_deg: Option<f64>,
    z_min: Option<f64>,
    soft_l1: f64,
    soft_l2: f64,
}

/// The declared rotor rows of the quadrotor model, `(M^-1 u)_i`.
pub const ROTOR_ROWS: [&str; 4] = ["rotor1", "rotor2", "rotor3", "rotor4"];

/// How close to its bound a row counts as active in [`PlanActivity`].
pub const ACTIVE_TOLERANCE: f64 = 1e-6;

/// The rows of one plan (the solver's trajectory after a control step) that
/// are at their bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanActivity {
    /// Largest soft violation ([`ConstrainedOcpConfig::largest_violation`]).
    pub largest_violation: f64,
    /// Some rotor at zero or full thrust at some stage.
    pub rotor: bool,
    /// The tilt row at or beyond its limit at some stage.
    pub tilt: bool,
    /// The floor at or beyond its limit at some stage.
    pub floor: bool,
}

/// A tilt limit that is not an angle strictly between 0 and 180 degrees.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the tilt limit must be an angle in (0, 180) degrees, got {0}")]
pub struct TiltLimitError(pub f64);

impl TiltLimitError {
    /// `tilt_max_deg` if it is an angle in (0, 180) degrees (NaN is not).
    ///
    /// # Errors
    /// [`TiltLimitError`] otherwise.
    pub fn check(tilt_max_deg: f64) -> Result<f64, Self> {
        if tilt_max_deg > 0.0 && tilt_max_deg < 180.0 { Ok(tilt_max_deg) } else { Err(Self(tilt_max_deg)) }
    }
}

/// The constrained variant of the benchmark OCP: the nominal problem with
/// the exact rotor limits `0 <= (M^-1 u)_i <= F_max` as hard linear rows
/// instead of the rotor box, a soft tilt limit (the model's `tilt` row) and
/// a soft floor `z >= z_min`, both on stages 1..N with lower-side penalties
/// that are not scaled by the step.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstrainedOcpConfig {
    /// The nominal problem (its input box is not used).
    pub base: QuadrotorOcpConfig,
    /// `u = [fz, tx, ty, tz]` to rotor thrusts.
    pub inverse_mixer: kestrel::nalgebra::Matrix4<f64>,
    /// Largest thrust of one rotor (N).
    pub f_max: f64,
    /// `cos(tilt_max)`: the tilt row's lower bound.
    pub tilt_cos: f64,
    /// The tilt row's penalties (lower side).
    pub tilt_penalty: kestrel::ocp::SoftPenalty,
    /// The floor (m).
    pub z_min: f64,
    /// The floor's penalties (lower side).
    pub floor_penalty: kestrel::ocp::SoftPenalty,
}

impl ConstrainedOcpConfig {
    /// The variant of `spec` described by the built-in `constrained.toml`.
    ///
    /// # Errors
    /// A message if the file does not parse or holds what this code does
    /// not implement (per-rotor limits other than hard).
    pub fn from_spec(spec: &BenchmarkSpec) -> Result<Self, String> {
        Self::from_toml(spec, CONSTRAINED_TOML)
    }

    /// The variant of `spec` described by `text` (a `constrained.toml`).
    ///
    /// # Errors
    /// As [`ConstrainedOcpConfig::from_spec`].
    pub fn from_toml(spec: &BenchmarkSpec, text: &str) -> Result<Self, String> {
        let parsed: ConstrainedSpec = toml::from_str(text).map_err(|e| format!("constrained.toml: {e}"))?;
        if parsed.inputs.per_rotor_thrust != "hard" {
            return Err(format!(
                "constrained.toml: per_rotor_thrust = {:?}; only \"hard\" is implemented",
                parsed.inputs.per_rotor_thrust
            ));
        }
        let tilt_max = parsed.tilt.tilt_max_deg.ok_or("constrained.toml: [tilt] needs tilt_max_deg")?;
        let z_min = parsed.floor.z_min.ok_or("constrained.toml: [floor] needs z_min")?;
        let lower = |limit: &SoftLimit| kestrel::ocp::SoftPenalty {
            l1_lower: limit.soft_l1,
            l2_lower: limit.soft_l2,
            ..kestrel::ocp::SoftPenalty::default()
        };
        Ok(Self {
            base: QuadrotorOcpConfig::from_spec(spec),
            inverse_mixer: spec.vehicle.inverse_mixer(),
            f_max: spec.vehicle.f_max(),
            tilt_cos: tilt_max.to_radians().cos(),
            tilt_penalty: lower(&parsed.tilt),
            z_min,
            floor_penalty: lower(&parsed.floor),
        })
    }

    /// This variant with the tilt limit at `tilt_max_deg` instead of
    /// `constrained.toml`'s (the penalties stay): holding a horizontal
    /// force `F` takes a steady tilt of `atan(F / m g)`, 60 degrees at
    /// 1.73 m g, so a stronger wind needs a wider limit.
    ///
    /// # Errors
    /// [`TiltLimitError`] unless `0 < tilt_max_deg < 180` (NaN included).
    pub fn with_tilt_max_deg(self, tilt_max_deg: f64) -> Result<Self, TiltLimitError> {
        let deg = TiltLimitError::check(tilt_max_deg)?;
        Ok(Self { tilt_cos: deg.to_radians().cos(), ..self })
    }

    /// The constrained OCP as the model file declares it
    /// (`codegen/models/quadrotor.py`: the rotor rows `rotor1..4`, hard
    /// linear rows on stages 0..N-1; the soft `tilt` row on 1..N; the soft
    /// floor on `pz`, 1..N), with the declared tracking cost, no input box,
    /// and this configuration's numbers set by name: the weights, `F_max`,
    /// the tilt and floor limits and their penalties.
    ///
    /// # Errors
    /// An [`OcpError`] if the numbers are invalid, or if the model's rotor
    /// rows were generated for another mixer than this configuration's.
    pub fn build(&self) -> Result<quadrotor::Ocp, OcpError> {
        let base = &self.base;
        let tracking = Quadrotor::COSTS.iter().find(|c| c.name == "tracking").ok_or_else(|| OcpError::Invalid {
            field: "cost",
            reason: "the quadrotor model declares no `tracking` cost".into(),
        })?;
        let mut ocp = base
            .with_grid(quadrotor::Ocp::from_declaration(
                base.horizon,
                base.step,
                &base.params,
                &Quadrotor::declaration(),
            )?)?
            .with_cost(tracking)?;
        ocp.set_weight_diag(&base.w_diag)?;
        ocp.set_terminal_weight_diag(&base.w_e_diag)?;
        for (i, rotor) in ROTOR_ROWS.iter().enumerate() {
            let declared = Quadrotor::LINEAR_CONSTRAINTS.iter().find(|r| r.name == *rotor);
            let mixer_row: Vec<f64> = self.inverse_mixer.row(i).iter().copied().collect();
            if declared.is_none_or(|r| r.d != mixer_row.as_slice() || r.c.iter().any(|&c| c != 0.0)) {
                return Err(OcpError::Invalid {
                    field: rotor,
                    reason: "the model file's rotor row is not this vehicle's inverse mixer; regenerate the model"
                        .into(),
                });
            }
            ocp.set_all_bounds(rotor, 0.0, self.f_max)?;
        }
        ocp.set_all_bounds("tilt", self.tilt_cos, f64::INFINITY)?;
        ocp.set_all_penalties("tilt", self.tilt_penalty)?;
        ocp.set_all_bounds("pz", self.z_min, f64::INFINITY)?;
        ocp.set_all_penalties("pz", self.floor_penalty)?;
        Ok(ocp)
    }

    /// Which rows of a plan are at their bounds (within [`ACTIVE_TOLERANCE`]
    /// or beyond, for the soft rows), and its largest soft violation.
    #[must_use]
    pub fn plan_activity(
        &self,
        xs: &[kestrel::nalgebra::SVector<f64, { quadrotor::NX }>],
        us: &[kestrel::nalgebra::SVector<f64, { quadrotor::NU }>],
    ) -> PlanActivity {
        use quadrotor::state::{PZ, QX, QY};
        let tol = ACTIVE_TOLERANCE;
        let rotor = us.iter().any(|u| {
            let thrusts = self.inverse_mixer * u;
            thrusts.iter().any(|&f| f <= tol || f >= self.f_max - tol)
        });
        let tilt = xs.iter().skip(1).any(|x| 1.0 - 2.0 * (x[QX] * x[QX] + x[QY] * x[QY]) <= self.tilt_cos + tol);
        let floor = xs.iter().skip(1).any(|x| x[PZ] <= self.z_min + tol);
        PlanActivity { largest_violation: self.largest_violation(xs), rotor, tilt, floor }
    }

    /// The largest violation of the soft limits (floor in m, tilt row in
    /// its own unit, `cos(tilt_max) − (1 − 2(qx² + qy²))`) over stages 1..N.
    #[must_use]
    pub fn largest_violation(&self, xs: &[kestrel::nalgebra::SVector<f64, { quadrotor::NX }>]) -> f64 {
        use quadrotor::state::{PZ, QX, QY};
        xs.iter().skip(1).fold(0.0f64, |worst, x| {
            let tilt = 1.0 - 2.0 * (x[QX] * x[QX] + x[QY] * x[QY]);
            worst.max(self.z_min - x[PZ]).max(self.tilt_cos - tilt)
        })
    }
}
