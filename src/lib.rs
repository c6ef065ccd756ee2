//! # kestrel-app
//!
//! The `kestrel` command line and the quadrotor benchmark it flies, built on
//! the [`kestrel`] runtime exactly as a downstream crate would be: the
//! in-tree models come from `generated/` through `kestrel-build`, and
//! everything here (spec, trajectories, plants, closed loop, reports, plots)
//! uses the runtime's public API only.
//!
//! ```
//! use kestrel::Model;
//! use kestrel::nalgebra::SVector;
//! use kestrel_app::models::quadrotor::{self, Quadrotor};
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
#![deny(unsafe_code)]

pub mod benchmark;
pub mod instance;
pub mod report;
pub mod sim;
pub mod spec;
pub mod sweep;
pub mod trajectory;

/// The in-tree models (quadrotor, its motor-lag variant, cart-pole), one
/// module each, written by `kestrel-build` from `generated/*/manifest.json`.
#[allow(unsafe_code)] // the generated FFI declarations
pub mod models {
    kestrel::include_models!();
}
