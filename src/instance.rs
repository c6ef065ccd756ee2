//! One OCP instance as a JSON file, in the format of the acados reference
//! vectors (`data/benchmark/reference/*.json`): how a user reproduces and
//! shares a solve.

use std::path::Path;

use kestrel::ocp::OcpError;
use serde::{Deserialize, Serialize};

use crate::models::quadrotor;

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
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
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
    /// Descriptive (`hessian`, the Hessian a solve output used), not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hessian: Option<serde_json::Value>,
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
