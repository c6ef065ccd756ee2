//! One OCP instance as a JSON file, in the format of the acados reference
//! vectors (`data/benchmark/reference/*.json`): how a user reproduces and
//! shares a solve.

use std::path::Path;

use kestrel::nalgebra::SVector;
use kestrel::ocp::{OcpError, SoftPenalty};
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{HessianApproximation, SolveReport, SqpSettings, SqpStatus};
use kestrel::warm_start::{Multipliers, QpWarmStart, RiccatiWarmStart, WarmStart};
use serde::{Deserialize, Serialize};

use crate::benchmark::{ConstrainedOcpConfig, QuadrotorOcpConfig};
use crate::models::quadrotor;
use crate::spec::BenchmarkSpec;

/// Errors reading an instance.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InstanceError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The JSON is malformed or a field has the wrong type.
    #[error("{path}: {source}")]
    Json {
        /// File.
        path: String,
        /// serde's message names the field, line and column.
        source: serde_json::Error,
    },
    /// A field has the wrong size or value.
    #[error("{path}: field `{field}`: {reason}")]
    Field {
        /// File.
        path: String,
        /// Field name.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The solver could not be built or the solve failed.
    #[error("{path}: {reason}")]
    Solve {
        /// File.
        path: String,
        /// The solver's message.
        reason: String,
    },
}

/// What [`Instance::load_with`] accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest file (bytes); default 64 MiB.
    pub max_bytes: u64,
    /// Most stages; default [`kestrel::ocp::MAX_HORIZON`].
    pub max_horizon: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self { max_bytes: 64 << 20, max_horizon: kestrel::ocp::MAX_HORIZON }
    }
}

/// An OCP instance: initial state, references and optional overrides of the
/// benchmark's weights, bounds, step and horizon.
///
/// Unknown keys are errors naming the key (a typo such as `w_diag` would
/// otherwise fall back to the defaults without a word). The descriptive
/// keys of the acados reference vectors and of `kestrel solve`'s output are
/// known and carried as they are, so both files read back.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Instance {
    /// Initial state (13).
    pub x0: Vec<f64>,
    /// Stage references `[N][17]`.
    pub yref: Vec<Vec<f64>>,
    /// Terminal reference (7).
    pub yref_e: Vec<f64>,
    /// Stage weight diagonal (17).
    #[serde(rename = "W_diag", default, skip_serializing_if = "Option::is_none")]
    pub w_diag: Option<Vec<f64>>,
    /// Terminal weight diagonal (7).
    #[serde(rename = "W_e_diag", default, skip_serializing_if = "Option::is_none")]
    pub w_e_diag: Option<Vec<f64>>,
    /// Input lower bounds (4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lbu: Option<Vec<f64>>,
    /// Input upper bounds (4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ubu: Option<Vec<f64>>,
    /// Shooting interval (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<f64>,
    /// The interval lengths of a non-uniform grid (s), one per stage.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<Vec<f64>>,
    /// Horizon.
    #[serde(rename = "N", default, skip_serializing_if = "Option::is_none")]
    pub n: Option<usize>,
    /// A reference solution's states, if the file carries one.
    #[serde(rename = "X", default, skip_serializing_if = "Option::is_none")]
    pub x: Option<Vec<Vec<f64>>>,
    /// A reference solution's inputs.
    #[serde(rename = "U", default, skip_serializing_if = "Option::is_none")]
    pub u: Option<Vec<Vec<f64>>>,
    /// A reference solution's cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cost: Option<f64>,
    // Descriptive keys of the reference vectors and of solve outputs: where
    // the file came from and how it was solved; none changes the problem.
    /// Descriptive (`name`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<serde_json::Value>,
    /// Descriptive (`source`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<serde_json::Value>,
    /// Descriptive (`note`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<serde_json::Value>,
    /// Descriptive (`solver`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver: Option<serde_json::Value>,
    /// Descriptive (`check`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub check: Option<serde_json::Value>,
    /// Descriptive (`cost_convention`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cost_convention: Option<serde_json::Value>,
    /// Descriptive (`kkt_residual`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kkt_residual: Option<serde_json::Value>,
    /// Descriptive (`residuals`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residuals: Option<serde_json::Value>,
    /// Descriptive (`active_input_bounds`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub active_input_bounds: Option<serde_json::Value>,
    /// Descriptive (`status`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<serde_json::Value>,
    /// Descriptive (`sqp_iterations`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sqp_iterations: Option<serde_json::Value>,
    /// Descriptive (`qp_iterations`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qp_iterations: Option<serde_json::Value>,
    /// Descriptive (`solve_ms`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solve_ms: Option<serde_json::Value>,
    /// Descriptive (`qp_engine`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qp_engine: Option<serde_json::Value>,
    /// Descriptive (`ocp`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ocp: Option<serde_json::Value>,
    /// Descriptive (`largest_soft_violation`), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub largest_soft_violation: Option<serde_json::Value>,
    /// Descriptive (`hessian`, the Hessian a solve output used), not used
    /// (`settings.hessian` is the one used).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hessian: Option<serde_json::Value>,
    // Keys of the flight recorder's files (all optional; a file without
    // them is solved as before).
    /// Model parameters per stage `[N][NP]` (default: the spec's vehicle
    /// on every stage).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<Vec<Vec<f64>>>,
    /// The constrained variant's numbers: when given, its OCP is solved
    /// (unless `--ocp` says otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub constrained: Option<ConstrainedRecord>,
    /// Solver settings (default: `kestrel solve`'s options); a command-line
    /// option given explicitly replaces its part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<SolveSettings>,
    /// Initial guess of the states `[N+1][13]` (default: hover at `x0`'s
    /// position); needs `U_init`.
    #[serde(rename = "X_init", default, skip_serializing_if = "Option::is_none")]
    pub x_init: Option<Vec<Vec<f64>>>,
    /// Initial guess of the inputs `[N][4]`; needs `X_init`.
    #[serde(rename = "U_init", default, skip_serializing_if = "Option::is_none")]
    pub u_init: Option<Vec<Vec<f64>>>,
    /// Descriptive (`recorded`: where the flight recorder took the file
    /// from and what the flight's solve did), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorded: Option<serde_json::Value>,
    /// The solver state the recorded solve started from besides `X_init`
    /// and `U_init` (the SQP multipliers, the QP engine's warm start);
    /// needs both. Without it the solve starts from zero multipliers and a
    /// cold QP.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<WarmStartRecord>,
}

/// [`WarmStart`] as a file holds it: all of it but the iterate, which is
/// the instance's `X_init` and `U_init`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStartRecord {
    /// The SQP multipliers.
    pub multipliers: MultipliersRecord,
    /// The QP engine's warm start.
    pub qp: QpWarmStartRecord,
    /// RTI: the `x̂` the OCP held when the step's preparation ran (the last
    /// step's measurement), which the preparation's residuals use; the
    /// feedback then gets `x0`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x0_prepare: Option<Vec<f64>>,
}

/// [`Multipliers`], field by field (rows per stage).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // the fields of Multipliers
pub struct MultipliersRecord {
    pub pi: Vec<Vec<f64>>,
    pub lam_lbu: Vec<Vec<f64>>,
    pub lam_ubu: Vec<Vec<f64>>,
    pub lam_lbx: Vec<Vec<f64>>,
    pub lam_ubx: Vec<Vec<f64>>,
    pub lam_lg: Vec<Vec<f64>>,
    pub lam_ug: Vec<Vec<f64>>,
    pub lam_sl: Vec<Vec<f64>>,
    pub lam_su: Vec<Vec<f64>>,
}

/// [`QpWarmStart`], tagged by `engine`.
// One value per file: its size on the stack does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "engine", rename_all = "lowercase")]
pub enum QpWarmStartRecord {
    /// The engine's next solve started cold.
    Cold,
    /// The Riccati engine's last solution.
    Riccati(RiccatiWarmStartRecord),
}

/// [`RiccatiWarmStart`], field by field (rows per stage).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // the fields of RiccatiWarmStart
pub struct RiccatiWarmStartRecord {
    pub pi: Vec<Vec<f64>>,
    pub t_l: Vec<Vec<f64>>,
    pub t_u: Vec<Vec<f64>>,
    pub lam_l: Vec<Vec<f64>>,
    pub lam_u: Vec<Vec<f64>>,
    pub s_l: Vec<Vec<f64>>,
    pub s_u: Vec<Vec<f64>>,
    pub nu_l: Vec<Vec<f64>>,
    pub nu_u: Vec<Vec<f64>>,
}

impl WarmStartRecord {
    /// The record of `warm` (its iterate left out) and, for RTI, the `x̂`
    /// of the preparation.
    #[must_use]
    pub fn of(warm: &WarmStart, x0_prepare: Option<&[f64]>) -> Self {
        let m = &warm.multipliers;
        Self {
            multipliers: MultipliersRecord {
                pi: m.pi.clone(),
                lam_lbu: m.lam_lbu.clone(),
                lam_ubu: m.lam_ubu.clone(),
                lam_lbx: m.lam_lbx.clone(),
                lam_ubx: m.lam_ubx.clone(),
                lam_lg: m.lam_lg.clone(),
                lam_ug: m.lam_ug.clone(),
                lam_sl: m.lam_sl.clone(),
                lam_su: m.lam_su.clone(),
            },
            qp: match &warm.qp {
                QpWarmStart::Cold => QpWarmStartRecord::Cold,
                QpWarmStart::Riccati(r) => QpWarmStartRecord::Riccati(RiccatiWarmStartRecord {
                    pi: r.pi.clone(),
                    t_l: r.t_l.clone(),
                    t_u: r.t_u.clone(),
                    lam_l: r.lam_l.clone(),
                    lam_u: r.lam_u.clone(),
                    s_l: r.s_l.clone(),
                    s_u: r.s_u.clone(),
                    nu_l: r.nu_l.clone(),
                    nu_u: r.nu_u.clone(),
                }),
            },
            x0_prepare: x0_prepare.map(<[f64]>::to_vec),
        }
    }

    /// The runtime's warm start with the iterate `(x, u)`; the QP engine's
    /// part is left cold with `qp_cold` (a replay on another engine than
    /// the recorded one).
    #[must_use]
    pub fn warm_start(&self, x: &[Vec<f64>], u: &[Vec<f64>], qp_cold: bool) -> WarmStart {
        let m = &self.multipliers;
        WarmStart {
            x: x.to_vec(),
            u: u.to_vec(),
            multipliers: Multipliers {
                pi: m.pi.clone(),
                lam_lbu: m.lam_lbu.clone(),
                lam_ubu: m.lam_ubu.clone(),
                lam_lbx: m.lam_lbx.clone(),
                lam_ubx: m.lam_ubx.clone(),
                lam_lg: m.lam_lg.clone(),
                lam_ug: m.lam_ug.clone(),
                lam_sl: m.lam_sl.clone(),
                lam_su: m.lam_su.clone(),
            },
            qp: match &self.qp {
                _ if qp_cold => QpWarmStart::Cold,
                QpWarmStartRecord::Cold => QpWarmStart::Cold,
                QpWarmStartRecord::Riccati(r) => QpWarmStart::Riccati(RiccatiWarmStart {
                    pi: r.pi.clone(),
                    t_l: r.t_l.clone(),
                    t_u: r.t_u.clone(),
                    lam_l: r.lam_l.clone(),
                    lam_u: r.lam_u.clone(),
                    s_l: r.s_l.clone(),
                    s_u: r.s_u.clone(),
                    nu_l: r.nu_l.clone(),
                    nu_u: r.nu_u.clone(),
                }),
            },
        }
    }
}

/// How the OCP of an instance is solved: SQP to convergence or one RTI step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SolveMode {
    /// [`Solver::solve`](kestrel::sqp::Solver::solve).
    Sqp,
    /// [`Solver::prepare`](kestrel::sqp::Solver::prepare), then
    /// [`Solver::feedback`](kestrel::sqp::Solver::feedback) with `x0`.
    Rti,
}

/// The Hessian option, by its command-line name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HessianName {
    /// [`HessianApproximation::GaussNewton`].
    GaussNewton,
    /// [`HessianApproximation::Exact`].
    Exact,
    /// [`HessianApproximation::Adaptive`].
    Adaptive,
}

impl HessianName {
    /// The runtime's option.
    #[must_use]
    pub fn approximation(self) -> HessianApproximation {
        match self {
            Self::GaussNewton => HessianApproximation::GaussNewton,
            Self::Exact => HessianApproximation::Exact,
            Self::Adaptive => HessianApproximation::Adaptive,
        }
    }

    /// The name of a runtime option.
    #[must_use]
    pub fn of(h: HessianApproximation) -> Self {
        match h {
            HessianApproximation::GaussNewton => Self::GaussNewton,
            HessianApproximation::Exact => Self::Exact,
            HessianApproximation::Adaptive => Self::Adaptive,
        }
    }

    /// `gauss-newton`, `exact` or `adaptive`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::GaussNewton => "gauss-newton",
            Self::Exact => "exact",
            Self::Adaptive => "adaptive",
        }
    }
}

/// The QP engine and its settings (`settings.qp`, tagged by `engine`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "engine", rename_all = "lowercase")]
pub enum QpRecord {
    /// The Riccati interior-point engine with these settings.
    Riccati(RiccatiRecord),
    /// Clarabel with its default settings.
    Clarabel,
}

/// [`RiccatiSettings`], field by field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // the fields of RiccatiSettings
pub struct RiccatiRecord {
    pub max_iter: usize,
    pub tol_stat: f64,
    pub tol_eq: f64,
    pub tol_comp: f64,
    pub step_fraction: f64,
    pub min_initial_slack: f64,
    pub regularization: f64,
    pub warm_start: bool,
    pub warm_start_floor: f64,
    /// Absent in files written before it existed: the engine's default.
    #[serde(default = "default_warm_start_mu")]
    pub warm_start_mu: f64,
}

fn default_warm_start_mu() -> f64 {
    RiccatiSettings::default().warm_start_mu
}

impl From<&RiccatiSettings> for RiccatiRecord {
    fn from(s: &RiccatiSettings) -> Self {
        Self {
            max_iter: s.max_iter,
            tol_stat: s.tol_stat,
            tol_eq: s.tol_eq,
            tol_comp: s.tol_comp,
            step_fraction: s.step_fraction,
            min_initial_slack: s.min_initial_slack,
            regularization: s.regularization,
            warm_start: s.warm_start,
            warm_start_floor: s.warm_start_floor,
            warm_start_mu: s.warm_start_mu,
        }
    }
}

impl From<&RiccatiRecord> for RiccatiSettings {
    fn from(r: &RiccatiRecord) -> Self {
        Self {
            max_iter: r.max_iter,
            tol_stat: r.tol_stat,
            tol_eq: r.tol_eq,
            tol_comp: r.tol_comp,
            step_fraction: r.step_fraction,
            min_initial_slack: r.min_initial_slack,
            regularization: r.regularization,
            warm_start: r.warm_start,
            warm_start_floor: r.warm_start_floor,
            warm_start_mu: r.warm_start_mu,
        }
    }
}

impl QpRecord {
    /// A solver for `ocp` with this engine.
    ///
    /// # Errors
    /// The runtime's message for invalid settings.
    pub fn solver(&self, ocp: quadrotor::Ocp, settings: SqpSettings) -> Result<quadrotor::Solver, String> {
        match self {
            Self::Riccati(r) => quadrotor::Solver::with_riccati_settings(ocp, settings, r.into()),
            Self::Clarabel => quadrotor::Solver::with_clarabel(ocp, settings),
        }
        .map_err(|e| e.to_string())
    }
}

/// Everything of [`SqpSettings`] but the time limit (a budget makes a solve
/// depend on the machine; the recorder stores the iteration at which it
/// stopped as `max_iter`), plus the mode and the QP engine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // the fields of SqpSettings
pub struct SolveSettings {
    /// SQP or one RTI step.
    pub mode: SolveMode,
    pub max_iter: usize,
    pub tol_stat: f64,
    pub tol_eq: f64,
    pub tol_ineq: f64,
    pub tol_comp: f64,
    pub line_search: bool,
    pub min_step: f64,
    pub speculative_prepare: bool,
    pub hessian: HessianName,
    pub min_curvature: f64,
    /// Absent in files written before the setting existed: off.
    #[serde(default)]
    pub levenberg_marquardt: f64,
    /// The QP engine.
    pub qp: QpRecord,
}

impl SolveSettings {
    /// The record of `settings` (its time limit left out) with `mode` and `qp`.
    #[must_use]
    pub fn new(mode: SolveMode, settings: &SqpSettings, qp: QpRecord) -> Self {
        Self {
            mode,
            max_iter: settings.max_iter,
            tol_stat: settings.tol_stat,
            tol_eq: settings.tol_eq,
            tol_ineq: settings.tol_ineq,
            tol_comp: settings.tol_comp,
            line_search: settings.line_search,
            min_step: settings.min_step,
            speculative_prepare: settings.speculative_prepare,
            hessian: HessianName::of(settings.hessian),
            min_curvature: settings.min_curvature,
            levenberg_marquardt: settings.levenberg_marquardt,
            qp,
        }
    }

    /// The SQP settings (no time limit).
    #[must_use]
    pub fn sqp(&self) -> SqpSettings {
        SqpSettings {
            max_iter: self.max_iter,
            tol_stat: self.tol_stat,
            tol_eq: self.tol_eq,
            tol_ineq: self.tol_ineq,
            tol_comp: self.tol_comp,
            line_search: self.line_search,
            min_step: self.min_step,
            speculative_prepare: self.speculative_prepare,
            time_limit: None,
            hessian: self.hessian.approximation(),
            min_curvature: self.min_curvature,
            levenberg_marquardt: self.levenberg_marquardt,
        }
    }
}

/// The numbers of a [`ConstrainedOcpConfig`] besides its nominal base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstrainedRecord {
    /// Largest rotor thrust (N).
    pub f_max: f64,
    /// `cos(tilt_max)`.
    pub tilt_cos: f64,
    /// The floor (m).
    pub z_min: f64,
    /// Tilt row penalties `[l1_lower, l1_upper, l2_lower, l2_upper]`.
    pub tilt_penalty: [f64; 4],
    /// Floor penalties, as `tilt_penalty`.
    pub floor_penalty: [f64; 4],
    /// Inverse mixer `u -> [F1..F4]`, column-major.
    pub inverse_mixer: [f64; 16],
}

fn penalty_array(p: &SoftPenalty) -> [f64; 4] {
    [p.l1_lower, p.l1_upper, p.l2_lower, p.l2_upper]
}

fn penalty_of(a: &[f64; 4]) -> SoftPenalty {
    SoftPenalty { l1_lower: a[0], l1_upper: a[1], l2_lower: a[2], l2_upper: a[3] }
}

impl ConstrainedRecord {
    /// The record of `c` (its base is recorded by the instance's own keys).
    #[must_use]
    pub fn of(c: &ConstrainedOcpConfig) -> Self {
        let mut inverse_mixer = [0.0; 16];
        inverse_mixer.copy_from_slice(c.inverse_mixer.as_slice());
        Self {
            f_max: c.f_max,
            tilt_cos: c.tilt_cos,
            z_min: c.z_min,
            tilt_penalty: penalty_array(&c.tilt_penalty),
            floor_penalty: penalty_array(&c.floor_penalty),
            inverse_mixer,
        }
    }

    /// The constrained variant with this record's numbers on `base`.
    #[must_use]
    pub fn config(&self, base: QuadrotorOcpConfig) -> ConstrainedOcpConfig {
        ConstrainedOcpConfig {
            base,
            inverse_mixer: kestrel::nalgebra::Matrix4::from_column_slice(&self.inverse_mixer),
            f_max: self.f_max,
            tilt_cos: self.tilt_cos,
            tilt_penalty: penalty_of(&self.tilt_penalty),
            z_min: self.z_min,
            floor_penalty: penalty_of(&self.floor_penalty),
        }
    }
}

impl Instance {
    /// Reads and parses `path`; checks the shapes that do not depend on
    /// the benchmark (rows of `yref` against `N` when given).
    ///
    /// # Errors
    /// [`InstanceError`] naming the file and the field.
    pub fn load(path: &Path) -> Result<Self, InstanceError> {
        Self::load_with(path, &Limits::default())
    }

    /// [`Instance::load`] with explicit [`Limits`]: the file is read up to
    /// `max_bytes` (a device such as `/dev/zero` or a huge file is refused,
    /// not read to exhaustion) and may hold at most `max_horizon` stages.
    ///
    /// # Errors
    /// As [`Instance::load`], and [`InstanceError::Field`] beyond a limit.
    pub fn load_with(path: &Path, limits: &Limits) -> Result<Self, InstanceError> {
        use std::io::Read as _;
        let name = path.display().to_string();
        let io = |source| InstanceError::Io { path: name.clone(), source };
        let mut text = String::new();
        let file = std::fs::File::open(path).map_err(io)?;
        file.take(limits.max_bytes.saturating_add(1)).read_to_string(&mut text).map_err(io)?;
        if text.len() as u64 > limits.max_bytes {
            return Err(InstanceError::Field {
                path: name,
                field: "(file)".into(),
                reason: format!("larger than {} bytes (Limits::max_bytes)", limits.max_bytes),
            });
        }
        let instance = Self::parse(&text, &name)?;
        if instance.horizon() > limits.max_horizon {
            return Err(InstanceError::Field {
                path: name,
                field: "yref".into(),
                reason: format!(
                    "{} stages, more than {} (Limits::max_horizon)",
                    instance.horizon(),
                    limits.max_horizon
                ),
            });
        }
        Ok(instance)
    }

    /// Parses an instance from JSON text; `origin` names it in errors.
    ///
    /// # Errors
    /// [`InstanceError`] naming the field.
    pub fn parse(text: &str, origin: &str) -> Result<Self, InstanceError> {
        // serde_path_to_error names the field of a type error (`x0[1]`).
        let mut de = serde_json::Deserializer::from_str(text);
        let instance: Self = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let field = e.path().to_string();
            let source = e.into_inner();
            if field.is_empty() || field == "." {
                InstanceError::Json { path: origin.to_owned(), source }
            } else {
                InstanceError::Field { path: origin.to_owned(), field, reason: source.to_string() }
            }
        })?;
        let field = |field: &str, reason: String| InstanceError::Field {
            path: origin.to_owned(),
            field: field.to_owned(),
            reason,
        };
        if instance.yref.is_empty() {
            return Err(field("yref", "needs at least one stage".into()));
        }
        if let Some(n) = instance.n {
            if n != instance.yref.len() {
                return Err(field("yref", format!("has {} stages but N = {n}", instance.yref.len())));
            }
        }
        Ok(instance)
    }

    /// The horizon: `N` if given, else the number of stage references.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.n.unwrap_or(self.yref.len())
    }

    /// Loads this instance's data into `ocp`: x̂ (`x0`), the stage
    /// references (`yref`, one per stage) and the terminal reference
    /// (`yref_e`). The OCP's numbers (horizon, step, weights, bounds) come
    /// from [`QuadrotorOcpConfig::with_instance`](crate::benchmark::QuadrotorOcpConfig::with_instance).
    ///
    /// # Errors
    /// The [`OcpError`] of the first value the OCP rejects (wrong length,
    /// non-finite, more stages than the horizon).
    pub fn apply(&self, ocp: &mut quadrotor::Ocp) -> Result<(), OcpError> {
        ocp.set_x0(&self.x0)?;
        for (k, y) in self.yref.iter().enumerate() {
            ocp.set_yref(k, y)?;
        }
        ocp.set_yref_e(&self.yref_e)
    }
}

/// Options that replace parts of an instance's own settings (the command
/// line's, when given explicitly); `None` keeps the file's, or the default.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SolveOverrides {
    /// SQP or RTI (default `sqp`).
    pub mode: Option<SolveMode>,
    /// The QP engine (default: Riccati with [`RiccatiSettings::default`]).
    pub qp: Option<QpRecord>,
    /// All four SQP tolerances (default 1e-6).
    pub tol: Option<f64>,
    /// SQP iteration limit (default 100).
    pub max_iter: Option<usize>,
    /// Solve the constrained variant (default: when the file has `constrained`).
    pub constrained: Option<bool>,
    /// The Hessian (default `adaptive`).
    pub hessian: Option<HessianName>,
}

/// What `kestrel solve` writes: the problem, the solution and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[allow(missing_docs)] // the keys of the output file, documented in the README
pub struct SolveOutput {
    pub x0: Vec<f64>,
    pub yref: Vec<Vec<f64>>,
    pub yref_e: Vec<f64>,
    #[serde(rename = "X")]
    pub x: Vec<Vec<f64>>,
    #[serde(rename = "U")]
    pub u: Vec<Vec<f64>>,
    pub cost: f64,
    pub kkt_residual: f64,
    /// `converged`, `max_iterations`, `time_limit` or `rti_step`.
    pub status: &'static str,
    pub sqp_iterations: usize,
    pub qp_iterations: usize,
    pub solve_ms: f64,
    pub qp_engine: &'static str,
    /// `nominal` or `constrained`.
    pub ocp: &'static str,
    pub hessian: &'static str,
    pub largest_soft_violation: f64,
}

/// An instance solved by [`solve`].
#[derive(Debug, Clone)]
pub struct Solved {
    /// What `kestrel solve` writes.
    pub output: SolveOutput,
    /// The solver's report.
    pub report: SolveReport,
    /// The settings it ran with.
    pub settings: SolveSettings,
}

/// The name of a status, as `kestrel solve` writes it.
#[must_use]
pub fn status_name(status: SqpStatus) -> &'static str {
    match status {
        SqpStatus::Converged => "converged",
        SqpStatus::MaxIterations => "max_iterations",
        SqpStatus::TimeLimit => "time_limit",
        SqpStatus::RtiStep => "rti_step",
    }
}

fn rows<const N: usize>(
    origin: &str,
    field: &str,
    values: &[Vec<f64>],
    expected: usize,
) -> Result<Vec<SVector<f64, N>>, InstanceError> {
    let bad = |reason: String| InstanceError::Field { path: origin.to_owned(), field: field.to_owned(), reason };
    if values.len() != expected {
        return Err(bad(format!("has {} rows, expected {expected}", values.len())));
    }
    values
        .iter()
        .enumerate()
        .map(|(k, row)| {
            if row.len() != N {
                return Err(bad(format!("row {k} has {} entries, expected {N}", row.len())));
            }
            if let Some(v) = row.iter().find(|v| !v.is_finite()) {
                return Err(bad(format!("row {k} has the non-finite entry {v}")));
            }
            Ok(SVector::from_column_slice(row))
        })
        .collect()
}

/// Solves `instance` (`origin` names it in errors) on the benchmark OCP of
/// `spec` with the instance's settings, initial guess and parameters where
/// it has them, `overrides` replacing parts of them: what `kestrel solve`
/// does. A file of the flight recorder solves exactly as the recorded step
/// did (see the README, "Replaying a failure").
///
/// # Errors
/// [`InstanceError::Field`] naming the field the OCP or the solver rejects,
/// [`InstanceError::Solve`] when the solve fails.
pub fn solve(
    spec: &BenchmarkSpec,
    instance: &Instance,
    origin: &str,
    overrides: &SolveOverrides,
) -> Result<Solved, InstanceError> {
    let field = |field: &str| {
        let field = field.to_owned();
        move |e: OcpError| InstanceError::Field { path: origin.to_owned(), field: field.clone(), reason: e.to_string() }
    };
    let solve_error = |reason: String| InstanceError::Solve { path: origin.to_owned(), reason };
    let config = QuadrotorOcpConfig::from_spec(spec).with_instance(instance).map_err(field("(instance)"))?;
    let constrained = if overrides.constrained.unwrap_or(instance.constrained.is_some()) {
        Some(match &instance.constrained {
            Some(record) => record.config(config.clone()),
            None => ConstrainedOcpConfig {
                base: config.clone(),
                ..ConstrainedOcpConfig::from_spec(spec).map_err(solve_error)?
            },
        })
    } else {
        None
    };
    let mut ocp = match &constrained {
        None => config.build(),
        Some(c) => c.build(),
    }
    .map_err(field("(ocp)"))?;
    instance.apply(&mut ocp).map_err(field("(instance)"))?;
    let n = instance.horizon();
    if let Some(params) = &instance.parameters {
        let params = rows::<{ quadrotor::NP }>(origin, "parameters", params, n)?;
        for (k, p) in params.iter().enumerate() {
            ocp.set_parameters(k, p.as_slice()).map_err(field("parameters"))?;
        }
    }
    let file = instance.settings.as_ref();
    let mut settings = file.cloned().unwrap_or_else(|| {
        let sqp = SqpSettings::default().with_tolerance(1e-6);
        SolveSettings::new(SolveMode::Sqp, &sqp, QpRecord::Riccati((&RiccatiSettings::default()).into()))
    });
    if let Some(mode) = overrides.mode {
        settings.mode = mode;
    }
    if let Some(qp) = &overrides.qp {
        settings.qp = qp.clone();
    }
    if let Some(tol) = overrides.tol {
        (settings.tol_stat, settings.tol_eq, settings.tol_ineq, settings.tol_comp) = (tol, tol, tol, tol);
    }
    if let Some(max_iter) = overrides.max_iter {
        settings.max_iter = max_iter;
    }
    if let Some(hessian) = overrides.hessian {
        settings.hessian = hessian;
    }
    let mut solver = settings.qp.solver(ocp, settings.sqp()).map_err(solve_error)?;
    match (&instance.x_init, &instance.u_init) {
        (Some(xs), Some(us)) => {
            let xs = rows::<{ quadrotor::NX }>(origin, "X_init", xs, n + 1)?;
            let us = rows::<{ quadrotor::NU }>(origin, "U_init", us, n)?;
            solver.set_initial_guess(&xs, &us).map_err(|e| solve_error(e.to_string()))?;
        }
        (None, None) => {
            let mut hover = SVector::<f64, { quadrotor::NX }>::zeros();
            hover.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
            hover[quadrotor::state::QW] = 1.0;
            solver
                .set_constant_guess(&hover, &SVector::from(config.hover_input()))
                .map_err(|e| solve_error(e.to_string()))?;
        }
        (Some(_), None) => {
            return Err(InstanceError::Field {
                path: origin.to_owned(),
                field: "U_init".into(),
                reason: "missing: `X_init` needs `U_init`".into(),
            });
        }
        (None, Some(_)) => {
            return Err(InstanceError::Field {
                path: origin.to_owned(),
                field: "X_init".into(),
                reason: "missing: `U_init` needs `X_init`".into(),
            });
        }
    }
    if let Some(warm) = &instance.warm_start {
        let (Some(xs), Some(us)) = (&instance.x_init, &instance.u_init) else {
            return Err(InstanceError::Field {
                path: origin.to_owned(),
                field: "warm_start".into(),
                reason: "needs `X_init` and `U_init` (its iterate)".into(),
            });
        };
        // Another engine than the recorded one starts its QPs cold.
        let qp_cold = overrides.qp.as_ref().is_some_and(|qp| Some(qp) != file.map(|f| &f.qp));
        solver.set_warm_start(&warm.warm_start(xs, us, qp_cold)).map_err(|e| InstanceError::Field {
            path: origin.to_owned(),
            field: "warm_start".into(),
            reason: e.to_string(),
        })?;
    }
    // RTI: the preparation sees the x̂ the OCP held when it ran in flight.
    let x0_prepare = instance.warm_start.as_ref().and_then(|w| w.x0_prepare.as_deref());
    if let (SolveMode::Rti, Some(x0)) = (settings.mode, x0_prepare) {
        solver.ocp_mut().set_x0(x0).map_err(field("warm_start.x0_prepare"))?;
    }
    let report = match settings.mode {
        SolveMode::Sqp => solver.solve(),
        SolveMode::Rti => solver.prepare().and_then(|_| solver.feedback(&instance.x0)),
    }
    .map_err(|e| solve_error(e.to_string()))?;
    let output = SolveOutput {
        x0: instance.x0.clone(),
        yref: instance.yref.clone(),
        yref_e: instance.yref_e.clone(),
        x: solver.states().iter().map(|x| x.as_slice().to_vec()).collect(),
        u: solver.inputs().iter().map(|u| u.as_slice().to_vec()).collect(),
        cost: solver.cost(),
        kkt_residual: report.residuals.max(),
        status: status_name(report.status),
        sqp_iterations: report.sqp_iterations,
        qp_iterations: report.qp_iterations,
        solve_ms: report.timings.total.as_secs_f64() * 1e3,
        qp_engine: solver.engine_name(),
        ocp: if constrained.is_some() { "constrained" } else { "nominal" },
        hessian: settings.hessian.name(),
        largest_soft_violation: constrained.as_ref().map_or(0.0, |c| c.largest_violation(solver.states())),
    };
    Ok(Solved { output, report, settings })
}
