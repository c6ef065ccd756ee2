//! Closed-loop flight: plants, scenarios and the closed-loop runner.
//!
//! Plants: [`Rk4Plant`] (the model itself, RK4 at the plant step, the acados
//! anchor's plant) and [`PhysicsPlant`] (a rapier3d rigid body driven
//! through four clipped rotors, with ground contact).
//!
//! The runner sees the controller only through the public solver API
//! ([`kestrel::sqp::Solver`]: `shift`, `ocp_mut`, `prepare`/`feedback` or
//! `solve`), as an embedding application would, and the plant only through
//! [`Plant`]. Timing follows `[closed_loop]` of the benchmark toml: plant
//! step 1 ms, controller at 100 Hz with zero-order hold.

pub mod closed_loop;
pub mod estimator;
pub mod faults;
pub mod governor;
pub mod physics;
pub mod plant;
pub mod recorder;
pub mod scenario;

pub use closed_loop::{
    ClosedLoopConfig, DEFAULT_MAX_STEPS, MAX_PLANT_STEPS_PER_CONTROL, NodeClock, RunLog, Sample, SolverMode,
    StepRecord, StepStatus, fly, fly_rk4,
};
pub use estimator::EstimatorKind;
pub use physics::{PhysicsPlant, PhysicsSettings};
pub use plant::{Disturbance, Plant, Rk4Plant};
pub use scenario::{OcpVariant, PlantKind, RunSettings, Scenario, ScenarioError};

/// Errors of a closed-loop run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// Inconsistent configuration (steps, durations, initial state).
    #[error("invalid closed-loop configuration: {0}")]
    Config(String),
    /// The plant integration failed.
    #[error("plant failed at t = {t:.3} s: {reason}")]
    Plant {
        /// Simulation time (s).
        t: f64,
        /// What failed.
        reason: String,
    },
    /// The controller could not be built or its problem data was rejected.
    #[error("controller: {0}")]
    Controller(String),
}

/// The plant of kind `kind` for `vehicle`, at rest at `start` (on the
/// ground for the physics plant when `start.z = 0`), default settings.
///
/// # Errors
/// As the plants' constructors.
pub fn build_plant(
    kind: PlantKind,
    vehicle: &crate::spec::Vehicle,
    config: &ClosedLoopConfig,
    start: &kestrel::nalgebra::Vector3<f64>,
) -> Result<Box<dyn Plant>, SimError> {
    build_plant_with(kind, vehicle, config, start, &PhysicsSettings::default())
}

/// The plant of a scenario: its kind, at rest at the start of its
/// trajectory, with its `[physics]` settings.
///
/// # Errors
/// As the plants' constructors.
pub fn build_scenario_plant(
    scenario: &Scenario,
    vehicle: &crate::spec::Vehicle,
    config: &ClosedLoopConfig,
) -> Result<Box<dyn Plant>, SimError> {
    build_plant_with(scenario.plant, vehicle, config, &scenario.trajectory.start(), &scenario.physics)
}

fn build_plant_with(
    kind: PlantKind,
    vehicle: &crate::spec::Vehicle,
    config: &ClosedLoopConfig,
    start: &kestrel::nalgebra::Vector3<f64>,
    physics: &PhysicsSettings,
) -> Result<Box<dyn Plant>, SimError> {
    Ok(match kind {
        PlantKind::Rk4 => Box::new(Rk4Plant::at_rest(&config.ocp.params, config.plant_step, start)?),
        PlantKind::Physics => Box::new(PhysicsPlant::at_rest(vehicle, config.plant_step, start, physics.clone())?),
    })
}
