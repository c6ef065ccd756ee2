//! A car that follows a circle, controlled by kestrel's real-time iteration:
//! the whole path from your own model (`models/car.py`) to a closed loop.
//!
//! - `models/car.py` declares the model; `kestrel-codegen` wrote
//!   `generated/car/` from it (committed, so a build needs no Python);
//! - `build.rs` hands `generated/` to `kestrel-build`, which compiles the C
//!   and writes the typed module that [`models`] includes;
//! - [`controller`] builds the OCP and the controller, [`fly`] runs the
//!   closed loop with the model as the plant.

use kestrel::Model;
use kestrel::control::{Control, Controller, ControllerSettings, References};
use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::SqpSettings;

/// The generated model: `models::car` with `NX`, `NU`, `NP`, the indices
/// `state::PX` .., `input::STEER`, the type `Car` and the aliases `Ocp`,
/// `Solver`, `Kernels`.
pub mod models {
    kestrel::include_models!();
}

use models::car::{self, Car};

/// Shooting intervals of the OCP.
pub const HORIZON: usize = 30;
/// Shooting interval (s): the horizon looks 3 s ahead.
pub const STEP: f64 = 0.1;
/// Control period (s).
pub const CONTROL_PERIOD: f64 = 0.05;
/// The circle to follow: radius (m) and speed along it (m/s).
pub const RADIUS: f64 = 10.0;
/// Speed along the circle (m/s).
pub const SPEED: f64 = 2.0;

/// The reference channels, by the model's state names.
const CHANNELS: [&str; 4] = ["px", "py", "heading", "speed"];

/// The circle at time `t`: position, heading (continuous, not wrapped) and
/// speed, in the order of the reference channels.
#[must_use]
pub fn circle(t: f64) -> [f64; 4] {
    let angle = SPEED / RADIUS * t;
    [RADIUS * angle.cos(), RADIUS * angle.sin(), angle + core::f64::consts::FRAC_PI_2, SPEED]
}

/// The controller: tracking cost on `y = [x; u]`, terminal cost on the
/// state, acceleration and steering bounded, RTI at [`CONTROL_PERIOD`].
///
/// # Errors
/// Any error of the OCP, the solver or the reference layout.
pub fn controller() -> Result<(Controller<Car, 4, 2, 1>, References), Box<dyn std::error::Error>> {
    let params = Car::DEFAULT_PARAMETERS;
    let mut ocp = car::Ocp::new(HORIZON, STEP, &params, Vec::new(), 0)?;
    // Weights over [px, py, heading, speed, accel, steer].
    ocp.set_weight_diag(&[10.0, 10.0, 1.0, 1.0, 0.1, 1.0])?;
    ocp.set_terminal_weight_diag(&[10.0, 10.0, 1.0, 1.0])?;
    ocp.set_all_input_bounds(&[-3.0, -0.5], &[3.0, 0.5])?;
    let solver = car::Solver::with_riccati_settings(ocp, SqpSettings::default(), RiccatiSettings::realtime())?;
    let controller = Controller::new(solver, ControllerSettings::rti(CONTROL_PERIOD, SVector::zeros()))?;
    let references = References::for_model::<Car, 4, 2, 1>(&CHANNELS, &CHANNELS)?;
    Ok((controller, references))
}

/// What one closed-loop run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    /// Largest distance to the reference point after the first `settle` s (m).
    pub max_error: f64,
    /// Distance to the reference point at the end (m).
    pub final_error: f64,
    /// Control steps whose solve failed (the fallback input was applied).
    pub failed_steps: usize,
    /// Control steps flown.
    pub steps: usize,
}

/// Flies `seconds` from rest at `(4, -1)` facing +x, with the model (its
/// wheelbase 4 % longer than the controller believes) as the plant.
///
/// # Errors
/// Any error of the controller set-up or the plant.
pub fn fly(seconds: f64, settle: f64) -> Result<Flight, Box<dyn std::error::Error>> {
    let (mut controller, mut references) = controller()?;
    let mut plant = car::Kernels::new()?;
    let plant_params = SVector::from([Car::DEFAULT_PARAMETERS[car::param::WHEELBASE] * 1.04]);
    let mut x = SVector::from([4.0, -1.0, 0.0, 0.0]);
    controller.reset(&x, &SVector::zeros())?;

    let steps = (seconds / CONTROL_PERIOD).round() as usize;
    let mut flight = Flight { max_error: 0.0, final_error: 0.0, failed_steps: 0, steps };
    for i in 0..steps {
        let t = i as f64 * CONTROL_PERIOD;
        let ocp = controller.begin_step()?;
        references.fill(ocp, |k| t + k as f64 * STEP, |t, out| out.copy_from_slice(&circle(t)))?;
        controller.prepare();
        let Control { u, result, .. } = controller.feedback(x.as_slice());
        flight.failed_steps += usize::from(result.is_err());
        x = plant.rk4(&x, &u, &plant_params, CONTROL_PERIOD)?;

        let reference = circle(t + CONTROL_PERIOD);
        let error = ((x[car::state::PX] - reference[0]).powi(2) + (x[car::state::PY] - reference[1]).powi(2)).sqrt();
        if t + CONTROL_PERIOD >= settle {
            flight.max_error = flight.max_error.max(error);
        }
        flight.final_error = error;
    }
    Ok(flight)
}
