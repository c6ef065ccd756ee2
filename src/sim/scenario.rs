//! Scenarios: a trajectory, a disturbance, a plant and a duration.
//!
//! The built-in scenarios are the benchmark toml's `[trajectory.*]`
//! sections (`line`, `circle`, `lemniscate`, `wind`, `infeasible`); a
//! `line_with_wind` section expands into one run per recorded force
//! fraction. Scenario files (TOML, see `scenarios/`) name a spec (vehicle
//! and OCP), a trajectory of it, the plant, a disturbance and a duration.

use std::path::{Path, PathBuf};
use std::time::Duration;

use kestrel::nalgebra::Vector3;
use kestrel::sqp::HessianApproximation;
use serde::Deserialize;

use crate::sim::closed_loop::SolverMode;
use crate::sim::estimator::EstimatorKind;
use crate::sim::faults::{FaultPlan, RawFaults};
use crate::sim::physics::PhysicsSettings;
use crate::sim::plant::Disturbance;
use crate::sim::recorder::RecorderSettings;
use crate::spec::{BenchmarkSpec, SpecError, TomlError, TrajectorySpec, from_toml};
use crate::trajectory::Trajectory;

/// Names of the built-in scenarios, in the order `kestrel bench` flies them.
pub const BUILTIN: [&str; 5] = ["line", "circle", "lemniscate", "wind", "infeasible"];

/// Which plant flies the scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// The model itself, RK4 at the plant step ([`crate::sim::Rk4Plant`]).
    Rk4,
    /// Rigid body with rotors and ground contact ([`crate::sim::PhysicsPlant`]).
    Physics,
}

impl PlantKind {
    /// The name used on the command line and in files.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Rk4 => "rk4",
            Self::Physics => "physics",
        }
    }

    /// Parses a plant name.
    ///
    /// # Errors
    /// A message listing the known plants.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "rk4" => Ok(Self::Rk4),
            "physics" => Ok(Self::Physics),
            other => Err(format!("unknown plant `{other}` (known: rk4, physics)")),
        }
    }
}

/// One closed-loop run to fly.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Name (`line`, `wind-0.10`, or a file's `name`).
    pub name: String,
    /// The reference.
    pub trajectory: Trajectory,
    /// External force on the plant.
    pub disturbance: Disturbance,
    /// Length of the run (s); the reference is held after its end.
    pub duration: f64,
    /// The plant.
    pub plant: PlantKind,
    /// For wind runs: the force in units of `m g`.
    pub wind_fraction: Option<f64>,
    /// The disturbance estimator a scenario file asks for (`estimator =
    /// "none" | "ekf" | "truth"`; the command line wins), `None` if it names
    /// none.
    pub estimator: Option<EstimatorKind>,
    /// Faults to inject (`[faults]` of a scenario file).
    pub faults: Option<FaultPlan>,
    /// The flight recorder's settings (`[recorder]`).
    pub recorder: RecorderSettings,
    /// The physics plant's effects (`[physics]`: motor lag, sensor noise,
    /// rotor efficiency, friction); the default for the RK4 plant.
    pub physics: PhysicsSettings,
    /// The controller settings a scenario file asks for (the command line
    /// wins); all `None` for a built-in scenario.
    pub settings: RunSettings,
}

/// Which OCP the controller solves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OcpVariant {
    /// The benchmark OCP.
    Nominal,
    /// Its constrained variant (`data/benchmark/constrained.toml`).
    Constrained,
}

/// Controller settings of a scenario file, each `None` when the file does
/// not set it: keys `ocp`, `hessian`, `governor`, `sqp_max_iter`,
/// `sqp_budget_ms`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSettings {
    /// `ocp = "nominal" | "constrained"`.
    pub ocp: Option<OcpVariant>,
    /// `hessian = "gauss-newton" | "exact" | "adaptive"`.
    pub hessian: Option<HessianApproximation>,
    /// `governor = "on" | "off"`: whether the reference clock may slow down
    /// ([`crate::sim::governor`]).
    pub governor: Option<bool>,
    /// `sqp_max_iter`: the SQP iteration limit of each step (>= 1).
    pub sqp_max_iter: Option<usize>,
    /// `sqp_budget_ms`: the wall-clock budget of each SQP solve (ms, > 0).
    pub sqp_budget: Option<Duration>,
    /// `estimator_motor_time_constant`: the first-order motor lag (s, > 0)
    /// the controller side assumes (the plant's own is `[physics]
    /// motor_time_constant`); the estimator predicts with the commanded
    /// input through it ([`crate::sim::estimator`]).
    pub motor_time_constant: Option<f64>,
    /// `stage_steps = "2x0.01,20x0.05"`: a non-uniform OCP grid in place of
    /// the spec's ([`crate::spec::parse_stage_steps`]).
    pub stage_steps: Option<Vec<f64>>,
    /// `line_search = "on" | "off"`: SQP with the backtracking line search
    /// instead of full steps.
    pub line_search: Option<bool>,
    /// `levenberg_marquardt = 1.0`: the Levenberg-Marquardt damping of the
    /// QP steps (`>= 0`, [`kestrel::sqp::SqpSettings::levenberg_marquardt`]).
    pub levenberg_marquardt: Option<f64>,
    /// `tilt_max_deg = 80`: the constrained OCP's tilt limit in degrees
    /// instead of `constrained.toml`'s (only with the constrained OCP).
    pub tilt_max_deg: Option<f64>,
    /// `estimator_gate = 20`: the estimator's innovation gate, a threshold
    /// of the normalised innovation squared (> 0), with the quiet force walk
    /// it allows ([`crate::sim::estimator::quadrotor_ekf`]).
    pub estimator_gate: Option<f64>,
}

/// Parses `on` / `off` (the `governor` key and `--governor`).
///
/// # Errors
/// A message naming the accepted values.
pub fn parse_on_off(value: &str) -> Result<bool, String> {
    match value {
        "on" => Ok(true),
        "off" => Ok(false),
        other => Err(format!("unknown value `{other}` (known: on, off)")),
    }
}

/// Checks an SQP time budget in milliseconds (`--sqp-budget-ms`, the
/// `sqp_budget_ms` key).
///
/// # Errors
/// A message for a budget that is not a positive number of milliseconds.
pub fn sqp_budget(ms: f64) -> Result<Duration, String> {
    if ms.is_finite() && ms > 0.0 && ms < 1e9 {
        Ok(Duration::from_secs_f64(ms * 1e-3))
    } else {
        Err(format!("must be a positive number of milliseconds, got {ms}"))
    }
}

/// Checks a Levenberg-Marquardt damping (`--levenberg-marquardt`, the
/// `levenberg_marquardt` key).
///
/// # Errors
/// A message for a damping that is negative or not finite.
pub fn levenberg_marquardt(lambda: f64) -> Result<f64, String> {
    if lambda.is_finite() && lambda >= 0.0 {
        Ok(lambda)
    } else {
        Err(format!("must be a finite number >= 0, got {lambda}"))
    }
}

/// Errors in finding or reading a scenario.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// Neither a trajectory of the spec nor a file.
    #[error("unknown scenario `{name}`: expected one of {} or a scenario file (.toml)", known.join(", "))]
    Unknown {
        /// What was asked for.
        name: String,
        /// The spec's trajectory names.
        known: Vec<String>,
    },
    /// The file cannot be read.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// TOML syntax, unknown or missing keys, wrong types.
    #[error("{origin}:{line}:{column}: {}{message}", .key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Parse {
        /// The file.
        origin: String,
        /// Dotted key of the offending entry, when there is one (for a
        /// missing key: the key that is missing).
        key: Option<String>,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error (in characters).
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A value that is out of range or inconsistent.
    #[error("{origin}: key `{key}`: {reason}")]
    Invalid {
        /// The file.
        origin: String,
        /// Dotted key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The spec the file names is invalid.
    #[error(transparent)]
    Spec(#[from] SpecError),
}

impl ScenarioError {
    /// The offending key, where there is one.
    #[must_use]
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Invalid { key, .. } => Some(key),
            Self::Parse { key, .. } => key.as_deref(),
            Self::Spec(e) => e.key(),
            _ => None,
        }
    }
}

impl Scenario {
    /// The scenarios of the spec's `[trajectory.<name>]`: one, or one per
    /// force fraction for a `line_with_wind` entry (`wind_fraction`
    /// replaces the recorded fractions).
    ///
    /// # Errors
    /// [`ScenarioError::Unknown`] if the spec has no such trajectory;
    /// [`ScenarioError::Invalid`] for a bad `wind_fraction`.
    pub fn builtin(spec: &BenchmarkSpec, name: &str, wind_fraction: Option<f64>) -> Result<Vec<Self>, ScenarioError> {
        let entry = spec.trajectory_spec(name).map_err(|_| ScenarioError::Unknown {
            name: name.to_owned(),
            known: spec.trajectory_names().iter().map(|s| (*s).to_owned()).collect(),
        })?;
        let trajectory = spec.trajectory(name)?;
        let duration = trajectory.duration();
        match entry {
            TrajectorySpec::LineWithWind { .. } => {
                let wind = entry.wind().expect("a line_with_wind entry has a wind");
                let fractions = match wind_fraction {
                    Some(f) => {
                        check_fraction(f, "--wind-fraction", "command line")?;
                        vec![f]
                    }
                    None => wind.fractions.clone(),
                };
                Ok(fractions
                    .into_iter()
                    .map(|f| Self {
                        name: format!("{name}-{f:.2}"),
                        trajectory: trajectory.clone(),
                        disturbance: Disturbance::Constant(wind.force(f, &spec.vehicle)),
                        duration,
                        plant: PlantKind::Rk4,
                        wind_fraction: Some(f),
                        estimator: None,
                        faults: None,
                        recorder: RecorderSettings::default(),
                        physics: PhysicsSettings::default(),
                        settings: RunSettings::default(),
                    })
                    .collect())
            }
            _ => Ok(vec![Self {
                name: name.to_owned(),
                trajectory,
                disturbance: Disturbance::None,
                duration,
                plant: PlantKind::Rk4,
                wind_fraction: None,
                estimator: None,
                faults: None,
                recorder: RecorderSettings::default(),
                physics: PhysicsSettings::default(),
                settings: RunSettings::default(),
            }]),
        }
    }
}

fn check_fraction(f: f64, key: &str, origin: &str) -> Result<(), ScenarioError> {
    if f.is_finite() && f >= 0.0 {
        Ok(())
    } else {
        Err(ScenarioError::Invalid {
            origin: origin.into(),
            key: key.into(),
            reason: format!("must be a finite force fraction >= 0 (in m g), got {f}"),
        })
    }
}

/// A scenario file, read and resolved.
#[derive(Debug, Clone)]
pub struct ScenarioFile {
    /// The spec it flies with (vehicle, OCP, closed-loop timing,
    /// trajectories): the one its `spec` key names, else the one given to
    /// [`ScenarioFile::load_with`] (`--spec`), else the built-in one.
    pub spec: BenchmarkSpec,
    /// The runs it defines (one; a wind trajectory without a disturbance
    /// table expands as the built-in does).
    pub scenarios: Vec<Scenario>,
    /// Solver the file asks for, if any (the command line wins).
    pub solver: Option<SolverMode>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: Option<String>,
    spec: Option<String>,
    trajectory: String,
    #[serde(default = "default_plant")]
    plant: String,
    solver: Option<String>,
    estimator: Option<String>,
    duration: Option<f64>,
    disturbance: Option<RawDisturbance>,
    faults: Option<RawFaults>,
    recorder: Option<RecorderSettings>,
    physics: Option<RawPhysics>,
    ocp: Option<String>,
    hessian: Option<String>,
    governor: Option<String>,
    sqp_max_iter: Option<i64>,
    sqp_budget_ms: Option<f64>,
    estimator_motor_time_constant: Option<f64>,
    stage_steps: Option<String>,
    line_search: Option<String>,
    levenberg_marquardt: Option<f64>,
    tilt_max_deg: Option<f64>,
    estimator_gate: Option<f64>,
}

/// `[physics]` as written in a scenario file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPhysics {
    motor_time_constant: Option<f64>,
    sensor_noise: Option<[f64; 4]>,
    noise_seed: Option<u64>,
    rotor_efficiency: Option<[f64; 4]>,
    friction: Option<f64>,
}

impl RawPhysics {
    /// The settings, each bad value an error naming its key.
    fn resolve(&self) -> Result<PhysicsSettings, (&'static str, String)> {
        let mut settings = PhysicsSettings::default();
        if let Some(tau) = self.motor_time_constant {
            if !(tau.is_finite() && tau > 0.0) {
                return Err(("physics.motor_time_constant", format!("must be a positive time in s, got {tau}")));
            }
            settings.motor_time_constant = Some(tau);
        }
        if let Some(sigma) = self.sensor_noise {
            if !sigma.iter().all(|s| s.is_finite() && *s >= 0.0) {
                return Err((
                    "physics.sensor_noise",
                    format!("standard deviations must be finite and >= 0, got {sigma:?}"),
                ));
            }
            settings.sensor_noise = Some(sigma);
        }
        if let Some(seed) = self.noise_seed {
            settings.noise_seed = seed;
        }
        if let Some(eff) = self.rotor_efficiency {
            if !eff.iter().all(|e| e.is_finite() && *e >= 0.0) {
                return Err(("physics.rotor_efficiency", format!("must be finite and >= 0, got {eff:?}")));
            }
            settings.rotor_efficiency = eff;
        }
        if let Some(mu) = self.friction {
            if !(mu.is_finite() && mu >= 0.0) {
                return Err(("physics.friction", format!("must be finite and >= 0, got {mu}")));
            }
            settings.friction = mu;
        }
        Ok(settings)
    }
}

fn default_plant() -> String {
    "rk4".into()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisturbance {
    kind: String,
    force: Option<[f64; 3]>,
    fraction: Option<f64>,
    direction: Option<[f64; 3]>,
    peak: Option<[f64; 3]>,
    peak_fraction: Option<f64>,
    start: Option<f64>,
    duration: Option<f64>,
}

impl ScenarioFile {
    /// Reads a scenario file. `spec` is `"builtin"` (the default) or a path
    /// relative to the file.
    ///
    /// # Errors
    /// Every [`ScenarioError`], naming the key.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        Self::load_with(path, None)
    }

    /// [`ScenarioFile::load`], where a file without a `spec` key flies with
    /// `given` (a spec named on the command line) instead of the built-in
    /// one.
    ///
    /// # Errors
    /// As [`ScenarioFile::load`], and [`ScenarioError::Invalid`] for a file
    /// that names a spec of its own as well: which one would fly is not
    /// clear, so neither does.
    pub fn load_with(path: &Path, given: Option<&BenchmarkSpec>) -> Result<Self, ScenarioError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ScenarioError::Io { path: path.to_path_buf(), source })?;
        Self::parse_with(&text, &path.display().to_string(), path.parent(), given)
    }

    /// Parses a scenario file's text; `origin` prefixes errors, `dir`
    /// resolves a relative `spec` path.
    ///
    /// # Errors
    /// As [`ScenarioFile::load`].
    pub fn parse(text: &str, origin: &str, dir: Option<&Path>) -> Result<Self, ScenarioError> {
        Self::parse_with(text, origin, dir, None)
    }

    /// [`ScenarioFile::parse`] with the spec of [`ScenarioFile::load_with`].
    ///
    /// # Errors
    /// As [`ScenarioFile::load_with`].
    pub fn parse_with(
        text: &str,
        origin: &str,
        dir: Option<&Path>,
        given: Option<&BenchmarkSpec>,
    ) -> Result<Self, ScenarioError> {
        let raw: RawScenario = from_toml(text).map_err(|TomlError { key, line, column, message }| {
            ScenarioError::Parse { origin: origin.into(), key, line, column, message }
        })?;
        let invalid =
            |key: &str, reason: String| ScenarioError::Invalid { origin: origin.into(), key: key.into(), reason };
        let spec = match (raw.spec.as_deref(), given) {
            (Some(named), Some(_)) => {
                return Err(invalid(
                    "spec",
                    format!(
                        "the file names the spec `{named}` and the command line gives one too (--spec); \
                         remove the file's `spec` key or drop --spec"
                    ),
                ));
            }
            (None, Some(given)) => given.clone(),
            (None | Some("builtin"), None) => BenchmarkSpec::builtin(),
            (Some(p), None) => {
                let p = Path::new(p);
                let full = if p.is_relative() { dir.unwrap_or(Path::new(".")).join(p) } else { p.to_path_buf() };
                BenchmarkSpec::load(&full)?
            }
        };
        let plant = PlantKind::parse(&raw.plant).map_err(|e| invalid("plant", e))?;
        let solver = match raw.solver.as_deref() {
            None => None,
            Some("sqp") => Some(SolverMode::Sqp),
            Some("rti") => Some(SolverMode::Rti),
            Some(other) => return Err(invalid("solver", format!("unknown solver `{other}` (known: sqp, rti)"))),
        };
        if spec.trajectory_spec(&raw.trajectory).is_err() {
            return Err(invalid(
                "trajectory",
                format!(
                    "no trajectory `{}` in the spec (known: {})",
                    raw.trajectory,
                    spec.trajectory_names().join(", ")
                ),
            ));
        }
        let mut scenarios = match &raw.disturbance {
            // A wind trajectory without its own disturbance flies its fractions.
            None => Scenario::builtin(&spec, &raw.trajectory, None)?,
            Some(d) => {
                let trajectory = spec.trajectory(&raw.trajectory)?;
                let disturbance = parse_disturbance(d, &spec, origin)?;
                vec![Scenario {
                    name: raw.trajectory.clone(),
                    duration: trajectory.duration(),
                    trajectory,
                    disturbance,
                    plant,
                    wind_fraction: d.fraction.filter(|_| d.kind == "constant"),
                    estimator: None,
                    faults: None,
                    recorder: RecorderSettings::default(),
                    physics: PhysicsSettings::default(),
                    settings: RunSettings::default(),
                }]
            }
        };
        if let Some(duration) = raw.duration {
            if !(duration.is_finite() && duration > 0.0) {
                return Err(invalid("duration", format!("must be positive, got {duration}")));
            }
        }
        let estimator =
            raw.estimator.as_deref().map(EstimatorKind::parse).transpose().map_err(|e| invalid("estimator", e))?;
        let settings = parse_settings(&raw, origin)?;
        let faults = match raw.faults {
            None => None,
            Some(f) => {
                let plan = f.resolve().map_err(|e| invalid(&e.key, e.reason))?;
                if plan.rotor.is_some() && plant != PlantKind::Physics {
                    return Err(invalid(
                        "faults.rotor",
                        format!("a rotor fault needs plant = \"physics\" (the {} plant has no rotors)", plant.name()),
                    ));
                }
                Some(plan)
            }
        };
        let physics = match &raw.physics {
            None => PhysicsSettings::default(),
            Some(_) if plant != PlantKind::Physics => {
                return Err(invalid(
                    "physics",
                    format!("needs plant = \"physics\" (the {} plant has no rotors, sensors or contact)", plant.name()),
                ));
            }
            Some(p) => p.resolve().map_err(|(key, reason)| invalid(key, reason))?,
        };
        let single = scenarios.len() == 1;
        for s in &mut scenarios {
            s.plant = plant;
            s.estimator = estimator;
            s.recorder = raw.recorder.unwrap_or_default();
            s.physics = physics.clone();
            if let Some(plan) = &faults {
                // The times against the run's length, here, so that the
                // error names the file and the key.
                let dt = spec.closed_loop.control_period;
                let steps = (raw.duration.unwrap_or(s.duration) / dt).round().max(0.0) as usize;
                plan.schedule(dt, steps).map_err(|e| invalid(&e.key, e.reason))?;
                s.faults = Some(plan.clone());
            }
            s.settings = settings.clone();
            if let Some(duration) = raw.duration {
                s.duration = duration;
            }
            if let Some(name) = &raw.name {
                s.name = if single { name.clone() } else { format!("{name}-{:.2}", s.wind_fraction.unwrap_or(0.0)) };
            }
        }
        Ok(Self { spec, scenarios, solver })
    }
}

/// The controller keys of a scenario file, each error naming its key.
fn parse_settings(raw: &RawScenario, origin: &str) -> Result<RunSettings, ScenarioError> {
    let invalid = |key: &str, reason: String| ScenarioError::Invalid { origin: origin.into(), key: key.into(), reason };
    let ocp = match raw.ocp.as_deref() {
        None => None,
        Some("nominal") => Some(OcpVariant::Nominal),
        Some("constrained") => Some(OcpVariant::Constrained),
        Some(other) => return Err(invalid("ocp", format!("unknown OCP `{other}` (known: nominal, constrained)"))),
    };
    let hessian = match raw.hessian.as_deref() {
        None => None,
        Some("gauss-newton") => Some(HessianApproximation::GaussNewton),
        Some("exact") => Some(HessianApproximation::Exact),
        Some("adaptive") => Some(HessianApproximation::Adaptive),
        Some(other) => {
            return Err(invalid(
                "hessian",
                format!("unknown Hessian `{other}` (known: gauss-newton, exact, adaptive)"),
            ));
        }
    };
    let governor = raw.governor.as_deref().map(parse_on_off).transpose().map_err(|e| invalid("governor", e))?;
    let sqp_max_iter = match raw.sqp_max_iter {
        None => None,
        Some(n) if n >= 1 => Some(usize::try_from(n).map_err(|_| invalid("sqp_max_iter", format!("too large: {n}")))?),
        Some(n) => return Err(invalid("sqp_max_iter", format!("must be at least 1, got {n}"))),
    };
    let sqp_budget = raw.sqp_budget_ms.map(sqp_budget).transpose().map_err(|e| invalid("sqp_budget_ms", e))?;
    let motor_time_constant = match raw.estimator_motor_time_constant {
        Some(tau) if !(tau.is_finite() && tau > 0.0) => {
            return Err(invalid("estimator_motor_time_constant", format!("must be positive, got {tau}")));
        }
        tau => tau,
    };
    let stage_steps = raw
        .stage_steps
        .as_deref()
        .map(crate::spec::parse_stage_steps)
        .transpose()
        .map_err(|e| invalid("stage_steps", e))?;
    let line_search =
        raw.line_search.as_deref().map(parse_on_off).transpose().map_err(|e| invalid("line_search", e))?;
    let levenberg_marquardt =
        raw.levenberg_marquardt.map(levenberg_marquardt).transpose().map_err(|e| invalid("levenberg_marquardt", e))?;
    let tilt_max_deg = raw
        .tilt_max_deg
        .map(crate::benchmark::TiltLimitError::check)
        .transpose()
        .map_err(|e| invalid("tilt_max_deg", e.to_string()))?;
    let estimator_gate =
        raw.estimator_gate.map(estimator_gate).transpose().map_err(|e| invalid("estimator_gate", e))?;
    Ok(RunSettings {
        ocp,
        hessian,
        governor,
        sqp_max_iter,
        sqp_budget,
        motor_time_constant,
        stage_steps,
        line_search,
        levenberg_marquardt,
        tilt_max_deg,
        estimator_gate,
    })
}

/// Checks an innovation gate's threshold (`estimator_gate`): finite and
/// positive.
///
/// # Errors
/// A message naming the bad value.
pub fn estimator_gate(threshold: f64) -> Result<f64, String> {
    if threshold.is_finite() && threshold > 0.0 {
        Ok(threshold)
    } else {
        Err(format!("must be a positive threshold of the normalised innovation squared (e.g. 20), got {threshold}"))
    }
}

fn parse_disturbance(d: &RawDisturbance, spec: &BenchmarkSpec, origin: &str) -> Result<Disturbance, ScenarioError> {
    let invalid = |key: &str, reason: String| ScenarioError::Invalid {
        origin: origin.into(),
        key: format!("disturbance.{key}"),
        reason,
    };
    let weight = spec.vehicle.hover_thrust();
    let direction = match d.direction {
        None => None,
        Some(v) => {
            let v = Vector3::from(v);
            let n = v.norm();
            if !(n.is_finite() && n > 0.0) {
                return Err(invalid("direction", "must be a non-zero finite vector".into()));
            }
            Some(v / n)
        }
    };
    // A force given either in N (`force`/`peak`) or as a fraction of m g along `direction`.
    let force =
        |vec: Option<[f64; 3]>, frac: Option<f64>, vkey: &str, fkey: &str| -> Result<Vector3<f64>, ScenarioError> {
            match (vec, frac) {
                (Some(_), Some(_)) => {
                    Err(invalid(fkey, format!("give either `{vkey}` (N) or `{fkey}` (m g), not both")))
                }
                (Some(v), None) => {
                    let v = Vector3::from(v);
                    if v.iter().all(|x| x.is_finite()) { Ok(v) } else { Err(invalid(vkey, "must be finite".into())) }
                }
                (None, Some(f)) => {
                    check_fraction(f, &format!("disturbance.{fkey}"), origin)?;
                    let dir = direction.ok_or_else(|| invalid("direction", format!("required with `{fkey}`")))?;
                    Ok(f * weight * dir)
                }
                (None, None) => Ok(Vector3::zeros()),
            }
        };
    match d.kind.as_str() {
        "none" => Ok(Disturbance::None),
        "constant" => {
            if d.force.is_none() && d.fraction.is_none() {
                return Err(invalid("force", "kind = \"constant\" needs `force` (N) or `fraction` (m g)".into()));
            }
            let f = force(d.force, d.fraction, "force", "fraction")?;
            match d.start {
                None => Ok(Disturbance::Constant(f)),
                Some(start) if start.is_finite() && start >= 0.0 => Ok(Disturbance::From { force: f, start }),
                Some(start) => Err(invalid("start", format!("must be >= 0, got {start}"))),
            }
        }
        "gust" => {
            let base = force(d.force, d.fraction, "force", "fraction")?;
            if d.peak.is_none() && d.peak_fraction.is_none() {
                return Err(invalid("peak", "kind = \"gust\" needs `peak` (N) or `peak_fraction` (m g)".into()));
            }
            let peak = force(d.peak, d.peak_fraction, "peak", "peak_fraction")?;
            let start = d.start.ok_or_else(|| invalid("start", "required for kind = \"gust\"".into()))?;
            let duration = d.duration.ok_or_else(|| invalid("duration", "required for kind = \"gust\"".into()))?;
            if !(start.is_finite() && start >= 0.0) {
                return Err(invalid("start", format!("must be >= 0, got {start}")));
            }
            if !(duration.is_finite() && duration > 0.0) {
                return Err(invalid("duration", format!("must be positive, got {duration}")));
            }
            Ok(Disturbance::Gust { base, peak, start, duration })
        }
        other => Err(invalid("kind", format!("unknown disturbance kind `{other}` (known: none, constant, gust)"))),
    }
}

/// Resolves a command-line scenario argument: a trajectory name of the
/// spec or a path to a scenario file. `given` is the spec named on the
/// command line (`--spec`), if any: the trajectory names are that spec's,
/// and files without a `spec` key fly with it; without it both use the
/// built-in spec. Returns the spec to fly with.
///
/// # Errors
/// [`ScenarioError::Unknown`] for a name that is neither; the file's errors,
/// among them [`ScenarioError::Invalid`] for a file with a `spec` key of its
/// own beside `given`.
pub fn resolve(
    given: Option<&BenchmarkSpec>,
    arg: &str,
    wind_fraction: Option<f64>,
) -> Result<(BenchmarkSpec, Vec<Scenario>, Option<SolverMode>), ScenarioError> {
    let builtin;
    let spec = match given {
        Some(spec) => spec,
        None => {
            builtin = BenchmarkSpec::builtin();
            &builtin
        }
    };
    if spec.trajectory_spec(arg).is_ok() {
        return Ok((spec.clone(), Scenario::builtin(spec, arg, wind_fraction)?, None));
    }
    let path = Path::new(arg);
    if path.extension().is_some_and(|e| e == "toml") || path.is_file() {
        let file = ScenarioFile::load_with(path, given)?;
        if wind_fraction.is_some() {
            return Err(ScenarioError::Invalid {
                origin: "command line".into(),
                key: "--wind-fraction".into(),
                reason: format!("applies to a built-in wind scenario, not to the file {arg} (set its [disturbance])"),
            });
        }
        let scenarios = file.scenarios;
        return Ok((file.spec, scenarios, file.solver));
    }
    Err(ScenarioError::Unknown {
        name: arg.to_owned(),
        known: spec.trajectory_names().iter().map(|s| (*s).to_owned()).collect(),
    })
}
