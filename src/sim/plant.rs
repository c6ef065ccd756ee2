//! Plants: what the controller flies. The `rk4` plant is the OCP's own model
//! integrated with classic RK4 at the plant step, the quaternion
//! re-normalised after every step, exactly as the acados anchor's plant
//! (`data/benchmark/quadrotor.toml`, `[closed_loop]`).

use kestrel::nalgebra::{SVector, Vector3};

use crate::models::quadrotor::{self, Quadrotor};
use crate::sim::SimError;
use kestrel::Model;

/// Quadrotor state `[r, v, q, w]`.
pub type State = SVector<f64, { quadrotor::NX }>;
/// Quadrotor input `[fz, tx, ty, tz]`.
pub type Input = SVector<f64, { quadrotor::NU }>;
/// Quadrotor parameters `[m, Ixx, Iyy, Izz, g, fext]`.
pub type Params = SVector<f64, { quadrotor::NP }>;

/// An external force on the plant only (world frame, N); the OCP model
/// stays nominal.
#[derive(Debug, Clone, PartialEq)]
pub enum Disturbance {
    /// No force.
    None,
    /// The same force for the whole run.
    Constant(Vector3<f64>),
    /// A "1 − cos" gust on top of a constant force:
    /// `f(t) = base + peak (1 − cos(2π (t − start)/duration)) / 2` for
    /// `start ≤ t ≤ start + duration`, `base` otherwise.
    Gust {
        /// Force outside the gust (N).
        base: Vector3<f64>,
        /// Extra force at the middle of the gust (N).
        peak: Vector3<f64>,
        /// Start of the gust (s).
        start: f64,
        /// Length of the gust (s, > 0).
        duration: f64,
    },
    /// No force before `start`, then `force` for the rest of the run (a
    /// wind that rises after take-off).
    From {
        /// Force from `start` on (N).
        force: Vector3<f64>,
        /// When it starts (s).
        start: f64,
    },
}

impl Disturbance {
    /// The force at time `t` (N, world frame).
    #[must_use]
    pub fn force(&self, t: f64) -> Vector3<f64> {
        match self {
            Self::None => Vector3::zeros(),
            Self::Constant(f) => *f,
            Self::Gust { base, peak, start, duration } => {
                let tau = (t - start) / duration;
                if (0.0..=1.0).contains(&tau) {
                    base + peak * (0.5 * (1.0 - (2.0 * std::f64::consts::PI * tau).cos()))
                } else {
                    *base
                }
            }
            Self::From { force, start } => {
                if t >= *start {
                    *force
                } else {
                    Vector3::zeros()
                }
            }
        }
    }

    /// The largest force magnitude over the run (N).
    #[must_use]
    pub fn max_magnitude(&self) -> f64 {
        match self {
            Self::None => 0.0,
            Self::Constant(f) => f.norm(),
            Self::Gust { base, peak, .. } => base.norm().max((base + peak).norm()),
            Self::From { force, .. } => force.norm(),
        }
    }
}

/// A simulated vehicle the closed loop can fly.
pub trait Plant {
    /// Short name (`rk4`, ...), as in the command line and the reports.
    fn name(&self) -> &'static str;
    /// Current state `[r, v, q, w]`, what the controller measures.
    fn state(&self) -> State;
    /// What the controller measures: [`Plant::state`] unless the plant
    /// models sensor noise.
    fn measurement(&mut self) -> State {
        self.state()
    }
    /// Simulation time (s).
    fn time(&self) -> f64;
    /// The integration step (s).
    fn plant_step(&self) -> f64;
    /// One plant step with input `u` and world-frame external force `f_ext`.
    ///
    /// # Errors
    /// [`SimError::Plant`] if the integration fails (non-finite state).
    fn step(&mut self, u: &Input, f_ext: &Vector3<f64>) -> Result<(), SimError>;
    /// Limits rotor `rotor` (1..4) to `fraction` of its full thrust from now
    /// on (a plant fault).
    ///
    /// # Errors
    /// [`SimError::Config`] for a plant without rotors (the default) or a
    /// rotor or fraction out of range.
    fn limit_rotor(&mut self, rotor: usize, fraction: f64) -> Result<(), SimError> {
        let _ = (rotor, fraction);
        Err(SimError::Config(format!("the {} plant has no rotors to limit (use the physics plant)", self.name())))
    }
    /// Holds `u` for `duration` seconds (zero-order hold), with the external
    /// force `disturbance` evaluated at every plant step.
    ///
    /// # Errors
    /// [`SimError::Plant`] if the integration fails (non-finite state);
    /// [`SimError::Config`] if `duration` is not a whole number of steps.
    fn advance(&mut self, u: &Input, duration: f64, disturbance: &Disturbance) -> Result<(), SimError> {
        let n = steps_in(duration, self.plant_step())?;
        for _ in 0..n {
            let f = disturbance.force(self.time());
            self.step(u, &f)?;
        }
        Ok(())
    }
}

/// The model's own dynamics, classic RK4 at `plant_step`, quaternion
/// re-normalised after every step; the external force enters through the
/// model's `fext_*` parameters.
pub struct Rk4Plant {
    kernels: quadrotor::Kernels,
    params: Params,
    x: State,
    t: f64,
    plant_step: f64,
    steps: u64,
}

impl core::fmt::Debug for Rk4Plant {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Rk4Plant")
            .field("x", &self.x)
            .field("t", &self.t)
            .field("plant_step", &self.plant_step)
            .finish()
    }
}

impl Rk4Plant {
    /// A plant at state `x0` (time 0) with parameters `params` (their
    /// `fext_*` entries are overwritten by the disturbance at every step).
    ///
    /// # Errors
    /// [`SimError::Config`] for a non-positive step or a non-finite state;
    /// [`SimError::Plant`] if the kernels cannot be created.
    pub fn new(params: &[f64; quadrotor::NP], plant_step: f64, x0: &State) -> Result<Self, SimError> {
        if !(plant_step.is_finite() && plant_step > 0.0) {
            return Err(SimError::Config(format!("plant_step must be positive, got {plant_step}")));
        }
        if !x0.iter().all(|v| v.is_finite()) {
            return Err(SimError::Config("initial plant state is not finite".into()));
        }
        let kernels = quadrotor::Kernels::new().map_err(|e| SimError::Plant { t: 0.0, reason: e.to_string() })?;
        Ok(Self { kernels, params: Params::from(*params), x: *x0, t: 0.0, plant_step, steps: 0 })
    }

    /// The plant of the benchmark: the vehicle of `params` at rest at
    /// `position`, level, and `plant_step` from the spec.
    ///
    /// # Errors
    /// As [`Rk4Plant::new`].
    pub fn at_rest(params: &[f64; quadrotor::NP], plant_step: f64, position: &Vector3<f64>) -> Result<Self, SimError> {
        Self::new(params, plant_step, &rest_state(position))
    }
}

impl Plant for Rk4Plant {
    fn name(&self) -> &'static str {
        "rk4"
    }

    fn state(&self) -> State {
        self.x
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn plant_step(&self) -> f64 {
        self.plant_step
    }

    fn step(&mut self, u: &Input, f_ext: &Vector3<f64>) -> Result<(), SimError> {
        self.params[quadrotor::param::FEXT_X] = f_ext.x;
        self.params[quadrotor::param::FEXT_Y] = f_ext.y;
        self.params[quadrotor::param::FEXT_Z] = f_ext.z;
        let next = self
            .kernels
            .rk4(&self.x, u, &self.params, self.plant_step)
            .map_err(|e| SimError::Plant { t: self.t, reason: e.to_string() })?;
        self.x = next;
        normalize_quaternion(&mut self.x);
        self.steps += 1;
        // Time from the step count: no drift from adding 1e-3 thousands of times.
        self.t = self.steps as f64 * self.plant_step;
        Ok(())
    }
}

/// Number of plant steps in `duration`, which must be a whole multiple of
/// `plant_step` (to 1e-9 relative).
///
/// # Errors
/// [`SimError::Config`] otherwise.
pub fn steps_in(duration: f64, plant_step: f64) -> Result<usize, SimError> {
    let ratio = duration / plant_step;
    let n = ratio.round();
    if !(n >= 1.0 && (ratio - n).abs() <= 1e-9 * n) {
        return Err(SimError::Config(format!(
            "control period {duration} s is not a whole multiple of the plant step {plant_step} s"
        )));
    }
    Ok(n as usize)
}

/// `[r, 0, (1, 0, 0, 0), 0]`: at rest, level, at `position`.
#[must_use]
pub fn rest_state(position: &Vector3<f64>) -> State {
    let mut x = State::zeros();
    x.fixed_rows_mut::<3>(quadrotor::state::PX).copy_from(position);
    x[quadrotor::state::QW] = 1.0;
    x
}

/// Scales the quaternion block of `x` to unit length (left alone if zero).
pub fn normalize_quaternion(x: &mut State) {
    let mut q = x.fixed_rows_mut::<4>(quadrotor::state::QW);
    let n = q.norm();
    if n > 0.0 {
        q /= n;
    }
}

/// Cosine of the tilt, `1 − 2 (qx² + qy²)` (the z entry of the body z axis
/// for a unit `q`); negative means flipped.
#[must_use]
pub fn tilt_cosine(x: &State) -> f64 {
    let (qx, qy) = (x[quadrotor::state::QX], x[quadrotor::state::QY]);
    1.0 - 2.0 * (qx * qx + qy * qy)
}

/// The generated model's default parameters (the toml's vehicle, no force).
#[must_use]
pub fn default_parameters() -> [f64; quadrotor::NP] {
    Quadrotor::DEFAULT_PARAMETERS
}
