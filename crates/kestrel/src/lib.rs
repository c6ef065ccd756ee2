//! # kestrel
//!
//! The runtime of a code-generating nonlinear model predictive controller.
//! A model is declared once in Python with CasADi (the `kestrel-codegen`
//! package): its continuous dynamics `x' = f(x, u, p)`, their Jacobians, the
//! RK4 step `x+ = F(x, u, p, h)` and its forward sensitivities are emitted as
//! C into a `generated/<model>/` folder of your crate. Your `build.rs` hands
//! that folder to `kestrel-build`, which compiles the C and writes one typed
//! module per model; [`include_models!`] brings them into your crate:
//!
//! ```ignore
//! // build.rs
//! fn main() {
//!     kestrel_build::Models::new("generated").compile().unwrap_or_else(|e| e.exit());
//! }
//!
//! // src/lib.rs
//! pub mod models {
//!     kestrel::include_models!();
//! }
//! ```
//!
//! Each module (`models::car`) has `NX`, `NU`, `NP`, named indices
//! (`state::X`, `input::STEER`, `param::WHEELBASE`), a unit type implementing
//! [`Model`] and aliases `Kernels`, `Ocp` and `Solver`:
//!
//! - [`model`]: [`Kernels`], checked, allocation-free evaluation of the C;
//! - [`ocp`]: the optimal control problem (horizon, cost, bounds, references);
//! - [`qp`]: the OCP-structured QP and its engines (a Riccati interior point
//!   method; Clarabel with the `clarabel` feature);
//! - [`cost`]: the kernels of costs declared in the model source;
//! - [`hessian`]: keeping the exact Hessian's stage blocks convex;
//! - [`sqp`]: SQP (Gauss-Newton or exact Hessian) and the real-time iteration (prepare/feedback);
//! - [`estimate`]: an extended Kalman filter of the state and chosen
//!   parameters (e.g. a disturbance) of any model;
//! - [`control`]: what a control loop needs around the solver (references by
//!   name, warm start, input clipping, fallback on a failed step);
//! - [`warm_start`]: reading and restoring the state a solve starts from
//!   (multipliers, the QP engine's warm start), for bit-exact replays;
//! - [`verify`]: finite-difference, integration-order and bad-input checks
//!   that any generated model can run in its own tests.
//!
//! [`nalgebra`] is re-exported: use `kestrel::nalgebra` and your versions
//! always match.
#![deny(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(clippy::undocumented_unsafe_blocks)]

pub mod casadi;
pub mod control;
pub mod cost;
pub mod error;
pub mod estimate;
pub mod hessian;
pub mod model;
pub mod ocp;
pub mod qp;
pub mod sqp;
pub mod verify;
pub mod warm_start;

pub use nalgebra;

pub use error::ModelError;
pub use model::{
    BoundRow, ConstraintRow, CostDef, CostKind, Declaration, Kernels, LinearRow, Model, ParameterSensitivities,
    PathConstraintValues, StepSensitivities,
};

/// Includes the model modules that `kestrel-build` wrote into `OUT_DIR`.
///
/// Call it inside the module that should hold them, e.g.
/// `pub mod models { kestrel::include_models!(); }`.
#[macro_export]
macro_rules! include_models {
    () => {
        include!(concat!(env!("OUT_DIR"), "/kestrel_models.rs"));
    };
}
