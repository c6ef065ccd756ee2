//! The benchmark specification (`data/benchmark/quadrotor.toml`).
//!
//! [`BenchmarkSpec`] is the typed, validated form of the toml: the vehicle,
//! the model dimensions, the OCP (horizon, weights, input bounds), the
//! closed-loop timing, the solver settings and the reference trajectories.
//! The toml is shared with the acados anchor, so parsing is strict: unknown
//! keys, missing keys, wrong types and out-of-range values are all
//! [`SpecError`]s naming the offending dotted key (`vehicle.mass`,
//! `trajectory.line.move_duration`, ...).
//!
//! ```
//! use kestrel_app::spec::BenchmarkSpec;
//!
//! let spec = BenchmarkSpec::builtin();
//! let (lbu, ubu) = spec.vehicle.input_bounds();
//! assert!(lbu[0] <= spec.vehicle.hover_thrust() && spec.vehicle.hover_thrust() <= ubu[0]);
//! let line = spec.trajectory("line")?;
//! assert_eq!(line.sample(line.duration() + 1.0).v.norm(), 0.0);
//! # Ok::<(), kestrel_app::spec::SpecError>(())
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use kestrel::nalgebra::{Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use crate::trajectory::{AscendCircle, Lemniscate3d, QuinticLine, Trajectory};

/// The committed benchmark toml, embedded at compile time.
pub const BUILTIN_TOML: &str = include_str!("../data/benchmark/quadrotor.toml");

/// Number of states of the benchmark model, `x = [r, v, q, w]`.
pub const NX: usize = 13;
/// Number of inputs of the benchmark model, `u = [fz, tx, ty, tz]`.
pub const NU: usize = 4;
/// Length of the stage output `y = [x; u]`.
pub const NY: usize = NX + NU;
/// Length of the terminal output `ye = [r; q]`.
pub const NY_E: usize = 7;

/// Tolerance on the `duration` fields, which restate sums of other fields
/// (the anchor asserts the same 1e-9).
const DURATION_TOL: f64 = 1e-9;

/// Errors reading or validating a benchmark specification.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpecError {
    /// The file could not be read.
    #[error("cannot read benchmark spec `{}`: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not TOML, or does not have the expected keys and types.
    #[error("{origin}:{line}:{column}: {}{message}", .key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Parse {
        /// File name or other description of the text.
        origin: String,
        /// Dotted key of the offending entry, when it could be located
        /// (for a missing key: the key that is missing).
        key: Option<String>,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error (in characters).
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A value parsed but is out of range or inconsistent.
    #[error("{origin}: `{key}` {reason}")]
    Invalid {
        /// File name or other description of the text.
        origin: String,
        /// Dotted key of the offending entry.
        key: String,
        /// What is wrong, e.g. "must be positive, got -1".
        reason: String,
    },
    /// [`BenchmarkSpec::trajectory`] was asked for a name the spec lacks.
    #[error("unknown trajectory `{name}`; known trajectories: {}", .known.join(", "))]
    UnknownTrajectory {
        /// The name asked for.
        name: String,
        /// The names in the spec, sorted.
        known: Vec<String>,
    },
}

impl SpecError {
    /// The dotted key this error is about, if any.
    #[must_use]
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Parse { key, .. } => key.as_deref(),
            Self::Invalid { key, .. } => Some(key),
            Self::Io { .. } | Self::UnknownTrajectory { .. } => None,
        }
    }
}

/// The whole benchmark: one `[section]` of the toml per field.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchmarkSpec {
    /// `[vehicle]`.
    pub vehicle: Vehicle,
    /// `[model]`.
    pub model: ModelSpec,
    /// `[ocp]`.
    pub ocp: OcpSpec,
    /// `[closed_loop]`.
    pub closed_loop: ClosedLoopSpec,
    /// `[solver]`.
    pub solver: SolverSpec,
    /// `[trajectory.<name>]`, by name.
    pub trajectory: BTreeMap<String, TrajectorySpec>,
}

/// `[vehicle]`: rigid-body and rotor parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    /// Free-form name.
    pub name: String,
    /// Mass (kg).
    pub mass: f64,
    /// Rotor centre to body centre (m).
    pub arm: f64,
    /// Rotor thrust coefficient (only `km / kf` enters the model).
    pub kf: f64,
    /// Rotor drag-torque coefficient (only `km / kf` enters the model).
    pub km: f64,
    /// Principal moments of inertia (kg m^2).
    pub inertia: [f64; 3],
    /// Full thrust of all four rotors over the weight.
    pub thrust_to_weight: f64,
    /// Gravitational acceleration (m/s^2).
    pub gravity: f64,
}

impl Vehicle {
    /// Maximum thrust of one rotor, `thrust_to_weight * mass * gravity / 4` (N).
    #[must_use]
    pub fn f_max(&self) -> f64 {
        self.thrust_to_weight * self.mass * self.gravity / 4.0
    }

    /// Yaw torque per unit rotor thrust, `km / kf` (m).
    #[must_use]
    pub fn drag_ratio(&self) -> f64 {
        self.km / self.kf
    }

    /// Thrust that balances gravity, `mass * gravity` (N).
    #[must_use]
    pub fn hover_thrust(&self) -> f64 {
        self.mass * self.gravity
    }

    /// Input reference `u_hover = [m g, 0, 0, 0]`.
    #[must_use]
    pub fn hover_input(&self) -> [f64; 4] {
        [self.hover_thrust(), 0.0, 0.0, 0.0]
    }

    /// The "rotor-box" bounds `(lbu, ubu)` on `u = [fz, tx, ty, tz]`:
    /// `fz in [0, 4 F_max]`, `tx, ty in ±arm F_max`, `tz in ±2 (km/kf) F_max`.
    ///
    /// This is the bounding box of the rotor polytope `mixer * [0, F_max]^4`,
    /// a relaxation (corners of the box are not reachable), as the anchor uses.
    #[must_use]
    pub fn input_bounds(&self) -> ([f64; 4], [f64; 4]) {
        let f = self.f_max();
        let ub = [4.0 * f, self.arm * f, self.arm * f, 2.0 * self.drag_ratio() * f];
        ([0.0, -ub[1], -ub[2], -ub[3]], ub)
    }

    /// Rotor thrusts `[F1, F2, F3, F4]` to `u = [fz, tx, ty, tz]` ("+" frame,
    /// rotor 1 on +x, counter-clockwise):
    /// `fz = ΣFi`, `tx = arm (F2 - F4)`, `ty = arm (F3 - F1)`,
    /// `tz = (km/kf) (F1 - F2 + F3 - F4)`.
    #[must_use]
    pub fn mixer(&self) -> Matrix4<f64> {
        let (l, k) = (self.arm, self.drag_ratio());
        #[rustfmt::skip]
        let m = Matrix4::new(
            1.0, 1.0, 1.0, 1.0,
            0.0, l, 0.0, -l,
            -l, 0.0, l, 0.0,
            k, -k, k, -k,
        );
        m
    }

    /// Inverse of [`Vehicle::mixer`]: `u` to rotor thrusts, in closed form
    /// (`F1 = fz/4 - ty/(2 arm) + tz/(4 k)`, ... with `k = km/kf`).
    #[must_use]
    pub fn inverse_mixer(&self) -> Matrix4<f64> {
        let a = 1.0 / (2.0 * self.arm);
        let b = 1.0 / (4.0 * self.drag_ratio());
        #[rustfmt::skip]
        let m = Matrix4::new(
            0.25, 0.0, -a, b,
            0.25, a, 0.0, -b,
            0.25, 0.0, a, b,
            0.25, -a, 0.0, -b,
        );
        m
    }
}

/// `[model]`: dimensions of the quadrotor model (13 states, 4 inputs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Number of states; must be [`NX`].
    pub states: usize,
    /// Number of inputs; must be [`NU`].
    pub inputs: usize,
}

/// `[ocp]`: horizon, integrator, least-squares weights and input bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OcpSpec {
    /// Number of shooting intervals `N` (>= 1).
    pub horizon_steps: usize,
    /// Shooting interval (s, > 0).
    pub step: f64,
    /// A non-uniform grid: the length of each of the `horizon_steps`
    /// intervals (s, > 0), in place of `step` for the OCP. Not in the
    /// benchmark; short first intervals resolve fast manoeuvres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage_steps: Option<Vec<f64>>,
    /// Integrator of one interval; must be `"rk4"`.
    pub integrator: String,
    /// Stage weight on `r - r_des`.
    pub w_position: [f64; 3],
    /// Stage weight on `v - v_des`.
    pub w_velocity: [f64; 3],
    /// Stage weight on `q - (1, 0, 0, 0)`, order `(qw, qx, qy, qz)`.
    pub w_quaternion: [f64; 4],
    /// Stage weight on `w`.
    pub w_rate: [f64; 3],
    /// Stage weight on `u - u_hover`.
    pub w_input: [f64; 4],
    /// Terminal weight on `r_N - r_des(t + N step)`.
    pub w_terminal_position: [f64; 3],
    /// Terminal weight on `q_N - (1, 0, 0, 0)`.
    pub w_terminal_quaternion: [f64; 4],
    /// Kind of input bounds; must be `"rotor-box"` (see [`Vehicle::input_bounds`]).
    pub input_bounds: String,
}

impl OcpSpec {
    /// Diagonal of the stage weight `W` on `y = [r, v, q, w, u]` (17), as
    /// written in the toml.
    ///
    /// acados multiplies every stage term by `step`:
    /// `J = Σ step · 0.5 ||y_k - yref_k||²_W + 0.5 ||ye_N - yref_e||²_We`.
    /// A solver whose stage cost has no `step` factor must use
    /// [`OcpSpec::stage_weight_diag_times_step`] instead.
    #[must_use]
    pub fn stage_weight_diag(&self) -> [f64; NY] {
        let mut w = [0.0; NY];
        let parts: [&[f64]; 5] = [&self.w_position, &self.w_velocity, &self.w_quaternion, &self.w_rate, &self.w_input];
        for (dst, src) in w.iter_mut().zip(parts.into_iter().flatten()) {
            *dst = *src;
        }
        w
    }

    /// `step * W`: the stage weight of the same objective written without
    /// acados' interval-length factor.
    #[must_use]
    pub fn stage_weight_diag_times_step(&self) -> [f64; NY] {
        self.stage_weight_diag().map(|w| w * self.step)
    }

    /// Diagonal of the terminal weight `We` on `ye = [r, q]` (7); never
    /// scaled by `step`.
    #[must_use]
    pub fn terminal_weight_diag(&self) -> [f64; NY_E] {
        let mut w = [0.0; NY_E];
        w[..3].copy_from_slice(&self.w_terminal_position);
        w[3..].copy_from_slice(&self.w_terminal_quaternion);
        w
    }

    /// Length of the horizon, `horizon_steps * step` (s), or the sum of
    /// `stage_steps`.
    #[must_use]
    pub fn horizon_time(&self) -> f64 {
        match &self.stage_steps {
            Some(steps) => steps.iter().sum(),
            None => self.horizon_steps as f64 * self.step,
        }
    }
}

/// Parses a shooting grid written as comma-separated interval lengths in
/// seconds, each optionally repeated as `COUNTxLENGTH`: `"2x0.01,20x0.05"`
/// is two 10 ms intervals, then twenty of 50 ms (`--stage-steps`, the
/// scenario files' `stage_steps`).
///
/// # Errors
/// A message naming the part that is not a count and a positive length,
/// or a grid longer than [`kestrel::ocp::MAX_HORIZON`].
pub fn parse_stage_steps(text: &str) -> Result<Vec<f64>, String> {
    let mut steps = Vec::new();
    for part in text.split(',').map(str::trim) {
        let (count, length) = match part.split_once('x') {
            Some((count, length)) => (count.trim().parse::<usize>().ok(), length.trim()),
            None => (Some(1), part),
        };
        let length = length.parse::<f64>().ok().filter(|h| h.is_finite() && *h > 0.0);
        let (Some(count @ 1..), Some(length)) = (count, length) else {
            return Err(format!("`{part}` is not an interval length in s or COUNTxLENGTH (e.g. `2x0.01,20x0.05`)"));
        };
        if steps.len() + count > kestrel::ocp::MAX_HORIZON {
            return Err(format!("more than {} intervals", kestrel::ocp::MAX_HORIZON));
        }
        steps.extend(std::iter::repeat_n(length, count));
    }
    Ok(steps)
}

/// `[closed_loop]`: controller and plant timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClosedLoopSpec {
    /// Controller period, zero-order hold (s, > 0).
    pub control_period: f64,
    /// Plant RK4 step (s, > 0, divides `control_period`).
    pub plant_step: f64,
}

impl ClosedLoopSpec {
    /// Plant steps per control period, `control_period / plant_step`
    /// (validated to be an integer up to round-off).
    #[must_use]
    pub fn plant_steps_per_control(&self) -> usize {
        (self.control_period / self.plant_step).round() as usize
    }
}

/// `[solver]`: SQP settings of the anchor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverSpec {
    /// Hessian approximation; must be `"gauss-newton"`.
    pub hessian: String,
    /// KKT tolerance of the full SQP (inf-norm of each of the four residuals).
    pub sqp_tol: f64,
    /// Iteration limit of the full SQP (>= 1).
    pub sqp_max_iter: usize,
}

/// `[trajectory.<name>]`, one variant per `kind`, fields as in the toml.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind")]
pub enum TrajectorySpec {
    /// `kind = "quintic_line"`: quintic move from `start` to `end`, then hover.
    #[serde(rename = "quintic_line")]
    QuinticLine {
        /// Position at `t = 0`.
        start: [f64; 3],
        /// Position from `move_duration` on.
        end: [f64; 3],
        /// Length of the move (s).
        move_duration: f64,
        /// Total length (s), `>= move_duration`.
        duration: f64,
        /// Reference yaw (rad); must be 0 (the attitude reference is the identity).
        yaw: f64,
    },
    /// `kind = "ascend_circle"`: quintic ascent to `center + radius e_x`, laps,
    /// hover.
    #[serde(rename = "ascend_circle")]
    AscendCircle {
        /// Position at `t = 0`.
        start: [f64; 3],
        /// Ascent time `Ta` (s).
        ascent_duration: f64,
        /// Centre of the circle.
        center: [f64; 3],
        /// Radius (m).
        radius: f64,
        /// Number of laps.
        laps: u32,
        /// Mean time per lap (s).
        lap_duration: f64,
        /// Final hover (s).
        hover_duration: f64,
        /// `ascent_duration + laps * lap_duration + hover_duration` (s).
        duration: f64,
    },
    /// `kind = "lemniscate3d"`: 3-D figure eight with phase ramps.
    #[serde(rename = "lemniscate3d")]
    Lemniscate3d {
        /// Centre of the figure.
        center: [f64; 3],
        /// `(a_x, a_y, a_z)` (m).
        amplitude: [f64; 3],
        /// Lap period at the cruise rate (s).
        lap_period: f64,
        /// Number of laps.
        laps: u32,
        /// Spin-up and spin-down time each (s).
        ramp_duration: f64,
        /// Final hover (s).
        hover_duration: f64,
        /// `2 ramp + (laps * lap_period - ramp) + hover` (s).
        duration: f64,
    },
    /// `kind = "line_with_wind"`: the `base` trajectory flown with a constant
    /// external force on the plant; see [`Wind`].
    #[serde(rename = "line_with_wind")]
    LineWithWind {
        /// Name of the trajectory flown (a `quintic_line` in the benchmark;
        /// any non-wind trajectory is accepted).
        base: String,
        /// Direction of the force (world frame; normalised before use).
        force_direction: [f64; 3],
        /// Recorded force magnitudes, in units of `m g`.
        force_fractions: Vec<f64>,
        /// Extended sweep, flown in order until the first loss, then the last
        /// entry (default empty).
        extended_fractions: Vec<f64>,
        /// Position error (m) above which tracking counts as lost.
        loss_threshold: f64,
    },
}

impl TrajectorySpec {
    /// The toml `kind`.
    #[must_use]
    pub fn kind(&self) -> &'static str {
        match self {
            Self::QuinticLine { .. } => "quintic_line",
            Self::AscendCircle { .. } => "ascend_circle",
            Self::Lemniscate3d { .. } => "lemniscate3d",
            Self::LineWithWind { .. } => "line_with_wind",
        }
    }

    /// The wind disturbance of a `line_with_wind` entry, `None` otherwise.
    #[must_use]
    pub fn wind(&self) -> Option<Wind> {
        match self {
            Self::LineWithWind { base, force_direction, force_fractions, extended_fractions, loss_threshold } => {
                let d = Vector3::from(*force_direction);
                Some(Wind {
                    base: base.clone(),
                    direction: d / d.norm(),
                    fractions: force_fractions.clone(),
                    extended_fractions: extended_fractions.clone(),
                    loss_threshold: *loss_threshold,
                })
            }
            _ => None,
        }
    }

    /// The trajectory itself; `None` for `line_with_wind`, which flies its
    /// base (use [`BenchmarkSpec::trajectory`] to resolve it).
    #[must_use]
    pub fn to_trajectory(&self) -> Option<Trajectory> {
        Some(match self {
            Self::QuinticLine { start, end, move_duration, duration, yaw } => Trajectory::Line(QuinticLine {
                start: Vector3::from(*start),
                end: Vector3::from(*end),
                move_duration: *move_duration,
                duration: *duration,
                yaw: *yaw,
            }),
            Self::AscendCircle {
                start, ascent_duration, center, radius, laps, lap_duration, hover_duration, ..
            } => Trajectory::AscendCircle(AscendCircle {
                start: Vector3::from(*start),
                ascent_duration: *ascent_duration,
                center: Vector3::from(*center),
                radius: *radius,
                laps: *laps,
                lap_duration: *lap_duration,
                hover_duration: *hover_duration,
            }),
            Self::Lemniscate3d { center, amplitude, lap_period, laps, ramp_duration, hover_duration, .. } => {
                Trajectory::Lemniscate(Lemniscate3d {
                    center: Vector3::from(*center),
                    amplitude: Vector3::from(*amplitude),
                    lap_period: *lap_period,
                    laps: *laps,
                    ramp_duration: *ramp_duration,
                    hover_duration: *hover_duration,
                })
            }
            Self::LineWithWind { .. } => return None,
        })
    }
}

/// The constant external force of a `line_with_wind` trajectory, applied to
/// the plant only (the OCP model stays nominal):
/// `v' += f_ext / m`, `f_ext = fraction * m g * direction`.
#[derive(Debug, Clone, PartialEq)]
pub struct Wind {
    /// The trajectory flown.
    pub base: String,
    /// Unit direction of the force (world frame), `force_direction` normalised
    /// as the anchor does.
    pub direction: Vector3<f64>,
    /// Recorded magnitudes (`force_fractions`, in `m g`).
    pub fractions: Vec<f64>,
    /// Extended sweep (`extended_fractions`, in `m g`).
    pub extended_fractions: Vec<f64>,
    /// Position error (m) above which tracking is lost.
    pub loss_threshold: f64,
}

impl Wind {
    /// External force (N, world frame) for `fraction` of the weight.
    #[must_use]
    pub fn force(&self, fraction: f64, vehicle: &Vehicle) -> Vector3<f64> {
        fraction * vehicle.hover_thrust() * self.direction
    }

    /// The full sweep: [`Wind::fractions`] then [`Wind::extended_fractions`].
    /// Walk it with [`Wind::next_in_sweep`].
    #[must_use]
    pub fn sweep(&self) -> Vec<f64> {
        self.fractions.iter().chain(&self.extended_fractions).copied().collect()
    }

    /// Index in [`Wind::sweep`] to fly after index `i`, given whether run
    /// `i` lost tracking; `None` when done. Every recorded fraction is flown;
    /// the extended ones in order until the first loss, then the last one
    /// (as the anchor's `bench.py`).
    #[must_use]
    pub fn next_in_sweep(&self, i: usize, lost: bool) -> Option<usize> {
        let len = self.fractions.len() + self.extended_fractions.len();
        let next = if lost && i >= self.fractions.len() && i + 1 < len { len - 1 } else { i + 1 };
        (next < len).then_some(next)
    }

    /// Whether tracking is lost: position error above
    /// [`Wind::loss_threshold`], or the vehicle flipped (body z pointing
    /// down, `1 - 2 (qx^2 + qy^2) < 0`, `q = (qw, qx, qy, qz)`).
    #[must_use]
    pub fn is_lost(&self, position_error: f64, q: [f64; 4]) -> bool {
        position_error > self.loss_threshold || 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]) < 0.0
    }
}

impl BenchmarkSpec {
    /// Parses and validates a benchmark toml; `origin` (a file name, say)
    /// prefixes every error message.
    ///
    /// # Errors
    /// [`SpecError::Parse`] for TOML syntax, missing or unknown keys and
    /// wrong types; [`SpecError::Invalid`] for out-of-range or inconsistent
    /// values. Both name the dotted key.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SpecError> {
        let raw: RawSpec = from_toml(text).map_err(|TomlError { key, line, column, message }| SpecError::Parse {
            origin: origin.to_owned(),
            key,
            line,
            column,
            message,
        })?;
        raw.validate(origin)
    }

    /// Reads and validates a benchmark toml file.
    ///
    /// # Errors
    /// [`SpecError::Io`] if the file cannot be read, otherwise as
    /// [`BenchmarkSpec::from_toml_str`] (with the path as origin).
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| SpecError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The committed `data/benchmark/quadrotor.toml` ([`BUILTIN_TOML`]).
    ///
    /// # Panics
    /// Never for the committed file; the unit tests parse it.
    #[must_use]
    pub fn builtin() -> Self {
        Self::from_toml_str(BUILTIN_TOML, "data/benchmark/quadrotor.toml")
            .expect("the committed data/benchmark/quadrotor.toml is valid (checked by the unit tests)")
    }

    /// The trajectory `name`; a `line_with_wind` entry resolves to its base.
    ///
    /// # Errors
    /// [`SpecError::UnknownTrajectory`] listing the known names (also if a
    /// wind entry's base is missing); [`SpecError::Invalid`] if a wind entry's
    /// base is itself a wind entry (only possible after editing the fields).
    pub fn trajectory(&self, name: &str) -> Result<Trajectory, SpecError> {
        let spec = self.trajectory_spec(name)?;
        let flown = match spec {
            TrajectorySpec::LineWithWind { base, .. } => self.trajectory_spec(base)?,
            other => other,
        };
        // `None` only for a wind entry whose base is a wind entry too.
        flown.to_trajectory().ok_or_else(|| SpecError::Invalid {
            origin: "benchmark spec".into(),
            key: format!("trajectory.{name}.base"),
            reason: "names a `line_with_wind` trajectory, which has no path of its own".into(),
        })
    }

    /// The `[trajectory.<name>]` entry.
    ///
    /// # Errors
    /// [`SpecError::UnknownTrajectory`] listing the known names.
    pub fn trajectory_spec(&self, name: &str) -> Result<&TrajectorySpec, SpecError> {
        self.trajectory.get(name).ok_or_else(|| SpecError::UnknownTrajectory {
            name: name.to_owned(),
            known: self.trajectory.keys().cloned().collect(),
        })
    }

    /// Names of all trajectories, sorted (not in file order).
    #[must_use]
    pub fn trajectory_names(&self) -> Vec<&str> {
        self.trajectory.keys().map(String::as_str).collect()
    }

    /// The wind of the first (by name) `line_with_wind` trajectory, if any;
    /// the benchmark has exactly one, `wind`.
    #[must_use]
    pub fn wind(&self) -> Option<Wind> {
        self.trajectory.values().find_map(TrajectorySpec::wind)
    }

    /// Warm-start shift as a fraction of one OCP interval,
    /// `control_period / ocp.step` (0.2 in the benchmark).
    #[must_use]
    pub fn warm_start_shift(&self) -> f64 {
        self.closed_loop.control_period / self.ocp.step
    }
}

// ---------------------------------------------------------------------------
// parsing
// ---------------------------------------------------------------------------

/// The toml as deserialized, before validation. Trajectories are read into a
/// flat struct (every field of every kind optional) rather than a serde
/// tagged enum: tagged enums buffer their content and lose the key path and
/// the source span, which would make type errors inside a trajectory
/// unlocatable.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    vehicle: Vehicle,
    model: ModelSpec,
    ocp: OcpSpec,
    closed_loop: ClosedLoopSpec,
    solver: SolverSpec,
    trajectory: BTreeMap<String, RawTrajectory>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTrajectory {
    kind: String,
    start: Option<[f64; 3]>,
    end: Option<[f64; 3]>,
    move_duration: Option<f64>,
    duration: Option<f64>,
    yaw: Option<f64>,
    ascent_duration: Option<f64>,
    center: Option<[f64; 3]>,
    radius: Option<f64>,
    laps: Option<u32>,
    lap_duration: Option<f64>,
    hover_duration: Option<f64>,
    amplitude: Option<[f64; 3]>,
    lap_period: Option<f64>,
    ramp_duration: Option<f64>,
    base: Option<String>,
    force_direction: Option<[f64; 3]>,
    force_fractions: Option<Vec<f64>>,
    extended_fractions: Option<Vec<f64>>,
    loss_threshold: Option<f64>,
}

const KINDS: [&str; 4] = ["quintic_line", "ascend_circle", "lemniscate3d", "line_with_wind"];

impl RawTrajectory {
    /// Names of the fields present (besides `kind`).
    fn present(&self) -> Vec<&'static str> {
        let flags = [
            ("start", self.start.is_some()),
            ("end", self.end.is_some()),
            ("move_duration", self.move_duration.is_some()),
            ("duration", self.duration.is_some()),
            ("yaw", self.yaw.is_some()),
            ("ascent_duration", self.ascent_duration.is_some()),
            ("center", self.center.is_some()),
            ("radius", self.radius.is_some()),
            ("laps", self.laps.is_some()),
            ("lap_duration", self.lap_duration.is_some()),
            ("hover_duration", self.hover_duration.is_some()),
            ("amplitude", self.amplitude.is_some()),
            ("lap_period", self.lap_period.is_some()),
            ("ramp_duration", self.ramp_duration.is_some()),
            ("base", self.base.is_some()),
            ("force_direction", self.force_direction.is_some()),
            ("force_fractions", self.force_fractions.is_some()),
            ("extended_fractions", self.extended_fractions.is_some()),
            ("loss_threshold", self.loss_threshold.is_some()),
        ];
        flags.into_iter().filter(|(_, p)| *p).map(|(n, _)| n).collect()
    }

    /// The typed entry; rejects fields of other kinds and missing fields.
    fn into_spec(self, c: &Checker<'_>, name: &str) -> Result<TrajectorySpec, SpecError> {
        let key = |field: &str| format!("trajectory.{name}.{field}");
        let allowed: &[&str] = match self.kind.as_str() {
            "quintic_line" => &["start", "end", "move_duration", "duration", "yaw"],
            "ascend_circle" => {
                &["start", "ascent_duration", "center", "radius", "laps", "lap_duration", "hover_duration", "duration"]
            }
            "lemniscate3d" => {
                &["center", "amplitude", "lap_period", "laps", "ramp_duration", "hover_duration", "duration"]
            }
            "line_with_wind" => &["base", "force_direction", "force_fractions", "extended_fractions", "loss_threshold"],
            other => {
                let kinds = KINDS.map(|k| format!("`{k}`")).join(", ");
                return Err(c.invalid(&key("kind"), format!("is `{other}`, expected one of {kinds}")));
            }
        };
        let kind = self.kind.clone();
        if let Some(extra) = self.present().into_iter().find(|f| !allowed.contains(f)) {
            return Err(c.invalid(&key(extra), format!("is not a field of kind `{kind}`")));
        }
        let need = |field: &str| c.invalid(&key(field), format!("is missing (required for kind `{kind}`)"));
        Ok(match self.kind.as_str() {
            "quintic_line" => TrajectorySpec::QuinticLine {
                start: self.start.ok_or_else(|| need("start"))?,
                end: self.end.ok_or_else(|| need("end"))?,
                move_duration: self.move_duration.ok_or_else(|| need("move_duration"))?,
                duration: self.duration.ok_or_else(|| need("duration"))?,
                yaw: self.yaw.ok_or_else(|| need("yaw"))?,
            },
            "ascend_circle" => TrajectorySpec::AscendCircle {
                start: self.start.ok_or_else(|| need("start"))?,
                ascent_duration: self.ascent_duration.ok_or_else(|| need("ascent_duration"))?,
                center: self.center.ok_or_else(|| need("center"))?,
                radius: self.radius.ok_or_else(|| need("radius"))?,
                laps: self.laps.ok_or_else(|| need("laps"))?,
                lap_duration: self.lap_duration.ok_or_else(|| need("lap_duration"))?,
                hover_duration: self.hover_duration.ok_or_else(|| need("hover_duration"))?,
                duration: self.duration.ok_or_else(|| need("duration"))?,
            },
            "lemniscate3d" => TrajectorySpec::Lemniscate3d {
                center: self.center.ok_or_else(|| need("center"))?,
                amplitude: self.amplitude.ok_or_else(|| need("amplitude"))?,
                lap_period: self.lap_period.ok_or_else(|| need("lap_period"))?,
                laps: self.laps.ok_or_else(|| need("laps"))?,
                ramp_duration: self.ramp_duration.ok_or_else(|| need("ramp_duration"))?,
                hover_duration: self.hover_duration.ok_or_else(|| need("hover_duration"))?,
                duration: self.duration.ok_or_else(|| need("duration"))?,
            },
            _ => TrajectorySpec::LineWithWind {
                base: self.base.ok_or_else(|| need("base"))?,
                force_direction: self.force_direction.ok_or_else(|| need("force_direction"))?,
                force_fractions: self.force_fractions.ok_or_else(|| need("force_fractions"))?,
                // Optional, as in the anchor (`wcfg.get("extended_fractions", [])`).
                extended_fractions: self.extended_fractions.unwrap_or_default(),
                loss_threshold: self.loss_threshold.ok_or_else(|| need("loss_threshold"))?,
            },
        })
    }
}

/// Range checks with the origin baked in.
struct Checker<'a> {
    origin: &'a str,
}

impl Checker<'_> {
    fn invalid(&self, key: &str, reason: String) -> SpecError {
        SpecError::Invalid { origin: self.origin.to_owned(), key: key.to_owned(), reason }
    }

    fn finite(&self, key: &str, v: f64) -> Result<(), SpecError> {
        if v.is_finite() { Ok(()) } else { Err(self.invalid(key, format!("must be finite, got {v}"))) }
    }

    fn positive(&self, key: &str, v: f64) -> Result<(), SpecError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.invalid(key, format!("must be positive and finite, got {v}")))
        }
    }

    fn nonnegative(&self, key: &str, v: f64) -> Result<(), SpecError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.invalid(key, format!("must be non-negative and finite, got {v}")))
        }
    }

    /// Applies `check` to every entry, naming it `key[i]`.
    fn each(
        &self,
        key: &str,
        values: &[f64],
        check: fn(&Self, &str, f64) -> Result<(), SpecError>,
    ) -> Result<(), SpecError> {
        values.iter().enumerate().try_for_each(|(i, v)| check(self, &format!("{key}[{i}]"), *v))
    }

    fn equals(&self, key: &str, got: &str, expected: &str, why: &str) -> Result<(), SpecError> {
        if got == expected {
            Ok(())
        } else {
            Err(self.invalid(key, format!("is \"{got}\", but only \"{expected}\" is supported ({why})")))
        }
    }

    fn duration_sum(&self, key: &str, got: f64, sum: f64, formula: &str) -> Result<(), SpecError> {
        if (got - sum).abs() <= DURATION_TOL {
            Ok(())
        } else {
            Err(self.invalid(key, format!("is {got}, but {formula} = {sum}")))
        }
    }
}

impl RawSpec {
    fn validate(self, origin: &str) -> Result<BenchmarkSpec, SpecError> {
        let c = Checker { origin };
        let v = &self.vehicle;
        if v.name.trim().is_empty() {
            return Err(c.invalid("vehicle.name", "must not be empty".into()));
        }
        for (key, value) in [
            ("vehicle.mass", v.mass),
            ("vehicle.arm", v.arm),
            ("vehicle.kf", v.kf),
            ("vehicle.km", v.km),
            ("vehicle.thrust_to_weight", v.thrust_to_weight),
            ("vehicle.gravity", v.gravity),
        ] {
            c.positive(key, value)?;
        }
        c.each("vehicle.inertia", &v.inertia, Checker::positive)?;
        if v.thrust_to_weight < 1.0 {
            // u_hover would lie outside the input bounds.
            return Err(c.invalid(
                "vehicle.thrust_to_weight",
                format!("is {}, below 1: the vehicle cannot hover", v.thrust_to_weight),
            ));
        }

        // The stage/terminal layouts (17, 7) are those of the 13-state model.
        if self.model.states != NX {
            return Err(c.invalid("model.states", format!("is {}, the quadrotor model has {NX}", self.model.states)));
        }
        if self.model.inputs != NU {
            return Err(c.invalid("model.inputs", format!("is {}, the quadrotor model has {NU}", self.model.inputs)));
        }

        let o = &self.ocp;
        if o.horizon_steps == 0 || o.horizon_steps > kestrel::ocp::MAX_HORIZON {
            return Err(c.invalid(
                "ocp.horizon_steps",
                format!("must be in 1..={}, got {}", kestrel::ocp::MAX_HORIZON, o.horizon_steps),
            ));
        }
        c.positive("ocp.step", o.step)?;
        if let Some(steps) = &o.stage_steps {
            if steps.len() != o.horizon_steps {
                return Err(c.invalid(
                    "ocp.stage_steps",
                    format!("has {} intervals, ocp.horizon_steps is {}", steps.len(), o.horizon_steps),
                ));
            }
            c.each("ocp.stage_steps", steps, Checker::positive)?;
        }
        c.equals("ocp.integrator", &o.integrator, "rk4", "one explicit RK4 step per interval")?;
        c.equals("ocp.input_bounds", &o.input_bounds, "rotor-box", "box derived from the rotor limits")?;
        for (key, w) in [
            ("ocp.w_position", &o.w_position[..]),
            ("ocp.w_velocity", &o.w_velocity[..]),
            ("ocp.w_quaternion", &o.w_quaternion[..]),
            ("ocp.w_rate", &o.w_rate[..]),
            ("ocp.w_input", &o.w_input[..]),
            ("ocp.w_terminal_position", &o.w_terminal_position[..]),
            ("ocp.w_terminal_quaternion", &o.w_terminal_quaternion[..]),
        ] {
            c.each(key, w, Checker::nonnegative)?;
        }

        let cl = &self.closed_loop;
        c.positive("closed_loop.control_period", cl.control_period)?;
        c.positive("closed_loop.plant_step", cl.plant_step)?;
        let ratio = cl.control_period / cl.plant_step;
        if ratio.round() < 1.0 || (ratio - ratio.round()).abs() > 1e-9 * ratio {
            return Err(c.invalid(
                "closed_loop.plant_step",
                format!("({}) must divide closed_loop.control_period ({})", cl.plant_step, cl.control_period),
            ));
        }

        let s = &self.solver;
        c.equals("solver.hessian", &s.hessian, "gauss-newton", "the linear least-squares cost's Gauss-Newton Hessian")?;
        c.positive("solver.sqp_tol", s.sqp_tol)?;
        if s.sqp_max_iter == 0 {
            return Err(c.invalid("solver.sqp_max_iter", "must be at least 1, got 0".into()));
        }

        let mut trajectory = BTreeMap::new();
        for (name, raw) in self.trajectory {
            let spec = raw.into_spec(&c, &name)?;
            validate_trajectory(&c, &name, &spec)?;
            trajectory.insert(name, spec);
        }
        // Wind bases are checked once every entry is known.
        for (name, spec) in &trajectory {
            if let TrajectorySpec::LineWithWind { base, .. } = spec {
                let key = format!("trajectory.{name}.base");
                match trajectory.get(base) {
                    None => {
                        let known: Vec<_> = trajectory.keys().map(String::as_str).collect();
                        return Err(c.invalid(
                            &key,
                            format!("names `{base}`, which is not a trajectory (known: {})", known.join(", ")),
                        ));
                    }
                    Some(TrajectorySpec::LineWithWind { .. }) => {
                        return Err(c.invalid(&key, format!("names `{base}`, itself a `line_with_wind` trajectory")));
                    }
                    Some(_) => {}
                }
            }
        }

        Ok(BenchmarkSpec {
            vehicle: self.vehicle,
            model: self.model,
            ocp: self.ocp,
            closed_loop: self.closed_loop,
            solver: self.solver,
            trajectory,
        })
    }
}

fn validate_trajectory(c: &Checker<'_>, name: &str, spec: &TrajectorySpec) -> Result<(), SpecError> {
    let key = |field: &str| format!("trajectory.{name}.{field}");
    let laps_ok = |laps: u32| {
        if laps >= 1 { Ok(()) } else { Err(c.invalid(&key("laps"), "must be at least 1, got 0".into())) }
    };
    match spec {
        TrajectorySpec::QuinticLine { start, end, move_duration, duration, yaw } => {
            c.each(&key("start"), start, Checker::finite)?;
            c.each(&key("end"), end, Checker::finite)?;
            c.positive(&key("move_duration"), *move_duration)?;
            c.positive(&key("duration"), *duration)?;
            if duration < move_duration {
                return Err(c.invalid(
                    &key("duration"),
                    format!("({duration}) must be at least move_duration ({move_duration})"),
                ));
            }
            // The OCP's attitude reference is the identity (yaw 0) for every
            // trajectory; a non-zero yaw would be silently ignored.
            if *yaw != 0.0 {
                return Err(c.invalid(
                    &key("yaw"),
                    format!("is {yaw}, but only 0 is supported (the attitude reference is the identity)"),
                ));
            }
        }
        TrajectorySpec::AscendCircle {
            start,
            ascent_duration,
            center,
            radius,
            laps,
            lap_duration,
            hover_duration,
            duration,
        } => {
            c.each(&key("start"), start, Checker::finite)?;
            c.positive(&key("ascent_duration"), *ascent_duration)?;
            c.each(&key("center"), center, Checker::finite)?;
            c.positive(&key("radius"), *radius)?;
            laps_ok(*laps)?;
            c.positive(&key("lap_duration"), *lap_duration)?;
            c.nonnegative(&key("hover_duration"), *hover_duration)?;
            c.finite(&key("duration"), *duration)?;
            let sum = ascent_duration + lap_duration * f64::from(*laps) + hover_duration;
            c.duration_sum(&key("duration"), *duration, sum, "ascent_duration + laps * lap_duration + hover_duration")?;
        }
        TrajectorySpec::Lemniscate3d {
            center,
            amplitude,
            lap_period,
            laps,
            ramp_duration,
            hover_duration,
            duration,
        } => {
            c.each(&key("center"), center, Checker::finite)?;
            c.each(&key("amplitude"), amplitude, Checker::nonnegative)?;
            c.positive(&key("lap_period"), *lap_period)?;
            laps_ok(*laps)?;
            c.positive(&key("ramp_duration"), *ramp_duration)?;
            c.nonnegative(&key("hover_duration"), *hover_duration)?;
            c.finite(&key("duration"), *duration)?;
            let laps_time = f64::from(*laps) * lap_period;
            if *ramp_duration > laps_time {
                return Err(c.invalid(
                    &key("ramp_duration"),
                    format!("({ramp_duration}) must not exceed laps * lap_period ({laps_time})"),
                ));
            }
            let sum = 2.0 * ramp_duration + (laps_time - ramp_duration) + hover_duration;
            c.duration_sum(
                &key("duration"),
                *duration,
                sum,
                "2 ramp_duration + (laps * lap_period - ramp_duration) + hover_duration",
            )?;
        }
        TrajectorySpec::LineWithWind {
            base: _,
            force_direction,
            force_fractions,
            extended_fractions,
            loss_threshold,
        } => {
            c.each(&key("force_direction"), force_direction, Checker::finite)?;
            if Vector3::from(*force_direction).norm() == 0.0 {
                return Err(c.invalid(&key("force_direction"), "must not be the zero vector".into()));
            }
            c.each(&key("force_fractions"), force_fractions, Checker::nonnegative)?;
            c.each(&key("extended_fractions"), extended_fractions, Checker::nonnegative)?;
            c.positive(&key("loss_threshold"), *loss_threshold)?;
        }
    }
    Ok(())
}

/// A TOML syntax or type error: the dotted key path of the offending entry
/// and where toml's own error puts it.
#[derive(Debug)]
pub(crate) struct TomlError {
    /// Dotted key path (for a missing key: the key that is missing); `None`
    /// for a syntax error or an error at the top level.
    pub key: Option<String>,
    /// 1-based line of toml's error span.
    pub line: usize,
    /// 1-based column (in characters) of toml's error span.
    pub column: usize,
    /// toml's message, without the source excerpt.
    pub message: String,
}

/// Deserializes a TOML document; errors name the key path
/// (`serde_path_to_error`) and keep toml's line and column.
pub(crate) fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, TomlError> {
    let error = |err: toml::de::Error, mut key: Option<String>| {
        let message = err.message().to_owned();
        // A missing key is reported at its table; name the key itself.
        if let Some(field) = message.strip_prefix("missing field `").and_then(|m| m.split('`').next()) {
            key = Some(match key {
                Some(table) => format!("{table}.{field}"),
                None => field.to_owned(),
            });
        }
        let before = &text[..err.span().map_or(0, |s| s.start).min(text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        TomlError { key, line, column, message }
    };
    let de = toml::de::Deserializer::parse(text).map_err(|e| error(e, None))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().iter().next().is_some().then(|| e.path().to_string());
        error(e.into_inner(), key)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn builtin_with(from: &str, to: &str) -> Result<BenchmarkSpec, SpecError> {
        assert!(BUILTIN_TOML.contains(from), "test edit `{from}` does not apply");
        BenchmarkSpec::from_toml_str(&BUILTIN_TOML.replacen(from, to, 1), "test.toml")
    }

    fn err_key(from: &str, to: &str) -> (Option<String>, String) {
        let e = builtin_with(from, to).expect_err("edit must be rejected");
        (e.key().map(str::to_owned), e.to_string())
    }

    #[test]
    fn builtin_parses_with_the_documented_values() {
        let s = BenchmarkSpec::builtin();
        assert_eq!(s.vehicle.name, "crazyflie-2.x-plus");
        assert_eq!(s.ocp.horizon_steps, 20);
        assert_eq!(s.ocp.step, 0.05);
        assert_eq!(s.model, ModelSpec { states: 13, inputs: 4 });
        assert_eq!(s.solver.sqp_max_iter, 50);
        assert_eq!(s.trajectory_names(), ["circle", "infeasible", "lemniscate", "line", "wind"]);
        assert_eq!(s.closed_loop.plant_steps_per_control(), 10);
        assert!((s.warm_start_shift() - 0.2).abs() < 1e-15);
        assert!((s.ocp.horizon_time() - 1.0).abs() < 1e-15);
        assert_eq!(s.trajectory("line").unwrap().duration(), 4.0);
        assert_eq!(s.trajectory("wind").unwrap(), s.trajectory("line").unwrap());
        assert_eq!(s.trajectory("circle").unwrap().duration(), 12.0);
        assert_eq!(s.trajectory("infeasible").unwrap().duration(), 5.5);
        assert_eq!(s.trajectory("lemniscate").unwrap().duration(), 12.0);
    }

    #[test]
    fn vehicle_derived_quantities() {
        let v = BenchmarkSpec::builtin().vehicle;
        let f = 2.25 * 0.027 * 9.81 / 4.0;
        assert_eq!(v.f_max(), f);
        assert_eq!(v.hover_thrust(), 0.027 * 9.81);
        assert_eq!(v.hover_input(), [0.027 * 9.81, 0.0, 0.0, 0.0]);
        assert!((v.drag_ratio() - 7.94e-12 / 3.16e-10).abs() < 1e-18);
        let (lb, ub) = v.input_bounds();
        assert_eq!(ub, [4.0 * f, 0.0397 * f, 0.0397 * f, 2.0 * v.drag_ratio() * f]);
        assert_eq!(lb, [0.0, -ub[1], -ub[2], -ub[3]]);
        assert!(lb[0] < v.hover_thrust() && v.hover_thrust() < ub[0]);
    }

    #[test]
    fn mixer_matches_the_toml_and_inverts() {
        let v = BenchmarkSpec::builtin().vehicle;
        let m = v.mixer();
        let rotors = kestrel::nalgebra::Vector4::new(0.01, 0.02, 0.03, 0.05);
        let u = m * rotors;
        let (l, k) = (v.arm, v.drag_ratio());
        let expected = [0.11, l * (0.02 - 0.05), l * (0.03 - 0.01), k * (0.01 - 0.02 + 0.03 - 0.05)];
        for i in 0..4 {
            assert!((u[i] - expected[i]).abs() < 1e-15, "u[{i}]");
        }
        let eye = m * v.inverse_mixer();
        assert!((eye - Matrix4::identity()).abs().max() < 1e-12, "{eye}");
        assert!((v.inverse_mixer() - m.try_inverse().unwrap()).abs().max() < 1e-6 * v.inverse_mixer().abs().max());
        // Each bound of the box is reached by some rotor corner.
        let (lb, ub) = v.input_bounds();
        let mut lo = [f64::INFINITY; 4];
        let mut hi = [f64::NEG_INFINITY; 4];
        for corner in 0..16u32 {
            let f = kestrel::nalgebra::Vector4::from_fn(|i, _| if corner >> i & 1 == 1 { v.f_max() } else { 0.0 });
            let u = m * f;
            for i in 0..4 {
                lo[i] = lo[i].min(u[i]);
                hi[i] = hi[i].max(u[i]);
            }
        }
        for i in 0..4 {
            assert!((lo[i] - lb[i]).abs() < 1e-15 && (hi[i] - ub[i]).abs() < 1e-15, "bound {i}");
        }
    }

    #[test]
    fn weight_layouts() {
        let o = BenchmarkSpec::builtin().ocp;
        let w = o.stage_weight_diag();
        assert_eq!(&w[0..3], &o.w_position);
        assert_eq!(&w[3..6], &o.w_velocity);
        assert_eq!(&w[6..10], &o.w_quaternion);
        assert_eq!(&w[10..13], &o.w_rate);
        assert_eq!(&w[13..17], &o.w_input);
        assert_eq!(o.stage_weight_diag_times_step()[0], 50.0 * 0.05);
        assert_eq!(o.terminal_weight_diag(), [50.0, 50.0, 50.0, 0.5, 0.5, 0.5, 0.5]);
    }

    #[test]
    fn wind_accessor_and_sweep() {
        let s = BenchmarkSpec::builtin();
        let w = s.wind().expect("the benchmark has a wind case");
        assert_eq!(w.base, "line");
        assert_eq!(w.direction, Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(w.fractions, [0.05, 0.1, 0.2, 0.3]);
        assert_eq!(w.extended_fractions.len(), 9);
        assert_eq!(w.loss_threshold, 0.5);
        assert_eq!(w.force(0.5, &s.vehicle), Vector3::new(0.5 * 0.027 * 9.81, 0.0, 0.0));
        assert!(s.trajectory["line"].wind().is_none());
        // Recorded runs are flown even when lost; extended jump to the last.
        assert_eq!(w.next_in_sweep(0, true), Some(1));
        assert_eq!(w.next_in_sweep(3, false), Some(4));
        assert_eq!(w.next_in_sweep(4, false), Some(5));
        assert_eq!(w.next_in_sweep(6, true), Some(12));
        assert_eq!(w.next_in_sweep(12, true), None);
        assert_eq!(w.next_in_sweep(11, false), Some(12));
        assert_eq!(w.sweep().len(), 13);
        assert!(w.is_lost(0.6, [1.0, 0.0, 0.0, 0.0]));
        assert!(!w.is_lost(0.4, [1.0, 0.0, 0.0, 0.0]));
        assert!(w.is_lost(0.0, [0.0, 1.0, 0.0, 0.0]));
        // A non-unit direction is normalised.
        let t = builtin_with("force_direction = [1.0, 0.0, 0.0]", "force_direction = [0.0, 3.0, 4.0]").unwrap();
        assert!((t.wind().unwrap().direction - Vector3::new(0.0, 0.6, 0.8)).norm() < 1e-16);
        // extended_fractions is optional.
        let t = builtin_with("extended_fractions = [0.5, 1.0, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.2]", "").unwrap();
        assert!(t.wind().unwrap().extended_fractions.is_empty());
    }

    #[test]
    fn parse_errors_name_the_key() {
        let cases = [
            ("mass = 0.027 ", "", "vehicle.mass"),
            ("mass = 0.027 ", "mass = \"heavy\" ", "vehicle.mass"),
            ("mass = 0.027 ", "mass = 0.027\ncolour = \"red\" ", "vehicle.colour"),
            ("inertia = [2.3951e-5, 2.3951e-5, 3.2347e-5]", "inertia = [2.3951e-5, 2.3951e-5]", "vehicle.inertia"),
            ("w_rate = [0.01, 0.01, 0.01]", "w_rate = [0.01, \"x\", 0.01]", "ocp.w_rate[1]"),
            ("horizon_steps = 20", "horizon_steps = -20", "ocp.horizon_steps"),
            ("move_duration = 2.0 ", "", "trajectory.line.move_duration"),
            ("laps = 2", "laps = 2.5", "trajectory.lemniscate.laps"),
            (
                "radius = 1.0\nlaps = 1\nlap_duration = 10.0",
                "radius = \"r\"\nlaps = 1\nlap_duration = 10.0",
                "trajectory.circle.radius",
            ),
            ("loss_threshold = 0.5", "loss_treshold = 0.5", "trajectory.wind.loss_treshold"),
            ("[solver]", "[solvers]", "solvers"),
            ("plant_step = 0.001", "plant_step = { value = 0.001 }", "closed_loop.plant_step"),
        ];
        for (from, to, key) in cases {
            let (got, msg) = err_key(from, to);
            assert_eq!(got.as_deref(), Some(key), "{msg}");
            assert!(msg.contains(&format!("`{key}`")) && msg.starts_with("test.toml:"), "{msg}");
        }
        // Missing section: reported with the section's name.
        let text = BUILTIN_TOML.replacen("[model]", "[modelx]", 1);
        let e = BenchmarkSpec::from_toml_str(&text, "t").unwrap_err();
        assert!(e.to_string().contains("modelx"), "{e}");
        // Syntax error: line and column, no key needed.
        let e = BenchmarkSpec::from_toml_str("[vehicle\nmass = 1", "bad.toml").unwrap_err();
        assert!(matches!(e, SpecError::Parse { line: 1, .. }), "{e}");
        assert!(e.to_string().starts_with("bad.toml:1:"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        let cases = [
            ("mass = 0.027 ", "mass = -0.027 ", "vehicle.mass"),
            ("gravity = 9.81", "gravity = nan", "vehicle.gravity"),
            (
                "inertia = [2.3951e-5, 2.3951e-5, 3.2347e-5]",
                "inertia = [2.3951e-5, 0.0, 3.2347e-5]",
                "vehicle.inertia[1]",
            ),
            ("thrust_to_weight = 2.25", "thrust_to_weight = 0.9", "vehicle.thrust_to_weight"),
            ("states = 13", "states = 12", "model.states"),
            ("horizon_steps = 20", "horizon_steps = 0", "ocp.horizon_steps"),
            ("step = 0.05 ", "step = 0.0 ", "ocp.step"),
            ("integrator = \"rk4\"", "integrator = \"euler\"", "ocp.integrator"),
            ("w_input = [1.0, 1000.0, 1000.0, 1000.0]", "w_input = [1.0, -1.0, 1000.0, 1000.0]", "ocp.w_input[1]"),
            ("w_velocity = [1.0, 1.0, 1.0]", "w_velocity = [1.0, inf, 1.0]", "ocp.w_velocity[1]"),
            ("input_bounds = \"rotor-box\"", "input_bounds = \"none\"", "ocp.input_bounds"),
            ("plant_step = 0.001", "plant_step = 0.003", "closed_loop.plant_step"),
            ("hessian = \"gauss-newton\"", "hessian = \"exact\"", "solver.hessian"),
            ("sqp_tol = 1e-6", "sqp_tol = 0.0", "solver.sqp_tol"),
            ("sqp_max_iter = 50", "sqp_max_iter = 0", "solver.sqp_max_iter"),
            ("duration = 4.0 ", "duration = 1.0 ", "trajectory.line.duration"),
            ("yaw = 0.0", "yaw = 0.5", "trajectory.line.yaw"),
            ("kind = \"quintic_line\"", "kind = \"spiral\"", "trajectory.line.kind"),
            ("kind = \"quintic_line\"", "kind = \"ascend_circle\"", "trajectory.line.end"),
            ("duration = 12.0           #", "duration = 12.5           #", "trajectory.circle.duration"),
            ("ramp_duration = 2.0 ", "ramp_duration = 20.0 ", "trajectory.lemniscate.ramp_duration"),
            ("laps = 2", "laps = 0", "trajectory.lemniscate.laps"),
            ("base = \"line\"", "base = \"lime\"", "trajectory.wind.base"),
            ("base = \"line\"", "base = \"wind\"", "trajectory.wind.base"),
            (
                "force_direction = [1.0, 0.0, 0.0]",
                "force_direction = [0.0, 0.0, 0.0]",
                "trajectory.wind.force_direction",
            ),
            ("force_fractions = [0.05,", "force_fractions = [-0.05,", "trajectory.wind.force_fractions[0]"),
            ("loss_threshold = 0.5", "", "trajectory.wind.loss_threshold"),
        ];
        for (from, to, key) in cases {
            let (got, msg) = err_key(from, to);
            assert_eq!(got.as_deref(), Some(key), "{msg}");
            assert!(msg.contains(&format!("`{key}`")), "{msg}");
        }
        let (_, msg) = err_key("mass = 0.027 ", "mass = -0.027 ");
        assert_eq!(msg, "test.toml: `vehicle.mass` must be positive and finite, got -0.027");
    }

    #[test]
    fn edited_wind_bases_are_errors_not_panics() {
        let mut s = BenchmarkSpec::builtin();
        let Some(TrajectorySpec::LineWithWind { base, .. }) = s.trajectory.get_mut("wind") else { panic!() };
        *base = "wind".into();
        assert_eq!(s.trajectory("wind").unwrap_err().key(), Some("trajectory.wind.base"));
        s.trajectory.remove("line");
        let Some(TrajectorySpec::LineWithWind { base, .. }) = s.trajectory.get_mut("wind") else { panic!() };
        *base = "line".into();
        assert!(matches!(s.trajectory("wind"), Err(SpecError::UnknownTrajectory { name, .. }) if name == "line"));
    }

    #[test]
    fn unknown_trajectory_lists_the_known_ones() {
        let e = BenchmarkSpec::builtin().trajectory("spiral").unwrap_err();
        assert!(matches!(&e, SpecError::UnknownTrajectory { name, known } if name == "spiral" && known.len() == 5));
        assert_eq!(
            e.to_string(),
            "unknown trajectory `spiral`; known trajectories: circle, infeasible, lemniscate, line, wind"
        );
    }

    #[test]
    fn load_reports_the_path() {
        let e = BenchmarkSpec::load(Path::new("/nonexistent/quadrotor.toml")).unwrap_err();
        assert!(matches!(e, SpecError::Io { .. }));
        assert!(e.to_string().contains("/nonexistent/quadrotor.toml"), "{e}");
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/quadrotor.toml");
        assert_eq!(BenchmarkSpec::load(&path).unwrap(), BenchmarkSpec::builtin());
    }

    #[test]
    fn serializes_back_to_an_equal_spec() {
        let s = BenchmarkSpec::builtin();
        let text = toml::to_string(&s).unwrap();
        assert_eq!(BenchmarkSpec::from_toml_str(&text, "roundtrip").unwrap(), s);
    }
}
