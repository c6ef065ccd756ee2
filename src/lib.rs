//! # kestrel
//!
//! Code-generating nonlinear model predictive control. A model is declared
//! once in Python with CasADi (`codegen/`); its continuous dynamics
//! `x' = f(x, u, p)`, their Jacobians, the RK4 step
//! `x+ = F(x, u, p, h)` and its forward sensitivities are emitted as C into
//! `generated/<model>/`, compiled by `build.rs` and exposed here as typed
//! Rust: one module per model in [`models`], implementing [`Model`], and
//! evaluated through [`Kernels`].
//!
//! ```
//! use kestrel::models::quadrotor::{self, Quadrotor};
//! use kestrel::Model;
//! use nalgebra::SVector;
//!
//! let mut kernels = quadrotor::Kernels::new()?;
//! let p = Quadrotor::default_parameters();
//! let mut x = SVector::<f64, 13>::zeros();
//! x[quadrotor::state::QW] = 1.0;
//! let hover = SVector::from([p[quadrotor::param::MASS] * p[quadrotor::param::GRAVITY], 0.0, 0.0, 0.0]);
//! let xdot = kernels.ode(&x, &hover, &p)?;
//! assert!(xdot.norm() < 1e-12);
//! # Ok::<(), kestrel::ModelError>(())
//! ```
#![deny(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(clippy::undocumented_unsafe_blocks)]

pub mod benchmark;
pub mod casadi;
pub mod error;
pub mod instance;
pub mod model;
pub mod ocp;
pub mod qp;
pub mod report;
pub mod sim;
pub mod spec;
pub mod sqp;
pub mod trajectory;

/// The generated models, one module each (written by `build.rs` from
/// `generated/*/manifest.json`).
pub mod models {
    include!(concat!(env!("OUT_DIR"), "/models.rs"));
}

pub use error::ModelError;
pub use model::{Kernels, Model, StepSensitivities};
