//! Shared helpers of the integration tests: seeded sampling of states,
//! inputs and parameters of the generated models, the vehicle spec of
//! `data/benchmark/quadrotor.toml` (finite differences and error measures
//! are the runtime's, in `kestrel::verify`).
//!
//! Every test binary includes this module with `mod common;` and uses only a
//! part of it.
#![allow(dead_code)]

use std::f64::consts::PI;
use std::path::PathBuf;

use kestrel::Model;
use kestrel::nalgebra::SVector;
use kestrel_app::models::cartpole::{self, Cartpole};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Quadrotor state.
pub type QuadX = SVector<f64, { quadrotor::NX }>;
/// Quadrotor input.
pub type QuadU = SVector<f64, { quadrotor::NU }>;
/// Quadrotor parameters.
pub type QuadP = SVector<f64, { quadrotor::NP }>;
/// Cart-pole state.
pub type CartX = SVector<f64, { cartpole::NX }>;
/// Cart-pole input.
pub type CartU = SVector<f64, { cartpole::NU }>;
/// Cart-pole parameters.
pub type CartP = SVector<f64, { cartpole::NP }>;

/// A deterministic generator: every test run draws the same points.
#[must_use]
pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// Uniform in `[lo, hi]`.
pub fn uniform(rng: &mut impl Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A unit quaternion `(qw, qx, qy, qz)` uniformly distributed on S^3
/// (Shoemake, "Uniform random rotations", Graphics Gems III, 1992).
pub fn uniform_quaternion(rng: &mut impl Rng) -> SVector<f64, 4> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (t2, t3) = (2.0 * PI * u2, 2.0 * PI * u3);
    // Shoemake's (x, y, z, w) = (a sin t2, a cos t2, b sin t3, b cos t3).
    SVector::from([b * t3.cos(), a * t2.sin(), a * t2.cos(), b * t3.sin()])
}

/// The `[vehicle]` table of `data/benchmark/quadrotor.toml`, read with the
/// `toml` crate (independently of `kestrel_app::spec`).
#[derive(Debug, Clone, Copy)]
pub struct Vehicle {
    /// kg.
    pub mass: f64,
    /// m, rotor centre to body centre.
    pub arm: f64,
    /// N / rpm^2.
    pub kf: f64,
    /// N m / rpm^2.
    pub km: f64,
    /// kg m^2, principal axes.
    pub inertia: [f64; 3],
    /// All rotors at full speed / weight.
    pub thrust_to_weight: f64,
    /// m / s^2.
    pub gravity: f64,
}

impl Vehicle {
    /// Reads the spec from the repository.
    ///
    /// # Panics
    /// When the file is missing or a field is absent.
    #[must_use]
    pub fn load() -> Self {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/quadrotor.toml");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let table: toml::Table = text.parse().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let vehicle = table["vehicle"].as_table().expect("[vehicle] table");
        let num = |key: &str| -> f64 {
            let v = &vehicle[key];
            v.as_float().or_else(|| v.as_integer().map(|i| i as f64)).unwrap_or_else(|| panic!("vehicle.{key}"))
        };
        let inertia = vehicle["inertia"].as_array().expect("vehicle.inertia");
        assert_eq!(inertia.len(), 3, "vehicle.inertia has three entries");
        let inertia = [0, 1, 2].map(|i| inertia[i].as_float().expect("inertia entry"));
        Self {
            mass: num("mass"),
            arm: num("arm"),
            kf: num("kf"),
            km: num("km"),
            inertia,
            thrust_to_weight: num("thrust_to_weight"),
            gravity: num("gravity"),
        }
    }

    /// The spec, read once per test binary.
    #[must_use]
    pub fn get() -> &'static Self {
        static VEHICLE: std::sync::OnceLock<Vehicle> = std::sync::OnceLock::new();
        VEHICLE.get_or_init(Self::load)
    }

    /// Thrust of one rotor at full speed, `thrust_to_weight m g / 4`.
    #[must_use]
    pub fn f_max(&self) -> f64 {
        self.thrust_to_weight * self.mass * self.gravity / 4.0
    }

    /// The box on `u = [fz, tx, ty, tz]` derived from the rotor limits.
    #[must_use]
    pub fn input_bounds(&self) -> (QuadU, QuadU) {
        let f = self.f_max();
        let yaw = 2.0 * (self.km / self.kf) * f;
        (
            QuadU::from([0.0, -self.arm * f, -self.arm * f, -yaw]),
            QuadU::from([4.0 * f, self.arm * f, self.arm * f, yaw]),
        )
    }

    /// Hover input `[m g, 0, 0, 0]` of the nominal vehicle.
    #[must_use]
    pub fn hover(&self) -> QuadU {
        QuadU::from([self.mass * self.gravity, 0.0, 0.0, 0.0])
    }
}

/// A random quadrotor state: position in ±5 m, velocity in ±5 m/s, a unit
/// quaternion uniform on S^3, body rates uniform in ±10 rad/s per axis.
pub fn random_quadrotor_state(rng: &mut impl Rng) -> QuadX {
    let mut x = QuadX::zeros();
    for i in quadrotor::state::PX..=quadrotor::state::VZ {
        x[i] = uniform(rng, -5.0, 5.0);
    }
    let q = uniform_quaternion(rng);
    x.fixed_rows_mut::<4>(quadrotor::state::QW).copy_from(&q);
    for i in quadrotor::state::WX..=quadrotor::state::WZ {
        x[i] = uniform(rng, -10.0, 10.0);
    }
    x
}

/// A random input uniform over the rotor box of `vehicle`.
pub fn random_quadrotor_input(rng: &mut impl Rng, vehicle: &Vehicle) -> QuadU {
    let (lo, hi) = vehicle.input_bounds();
    QuadU::from_fn(|i, _| uniform(rng, lo[i], hi[i]))
}

/// The default parameters with mass and each principal inertia scaled by a
/// factor uniform in [0.8, 1.2] and each component of `f_ext` uniform in
/// ±0.1 N. Gravity stays at its default.
pub fn random_quadrotor_parameters(rng: &mut impl Rng) -> QuadP {
    use quadrotor::param;
    let mut p = Quadrotor::default_parameters();
    for i in [param::MASS, param::IXX, param::IYY, param::IZZ] {
        p[i] *= uniform(rng, 0.8, 1.2);
    }
    for i in [param::FEXT_X, param::FEXT_Y, param::FEXT_Z] {
        p[i] = uniform(rng, -0.1, 0.1);
    }
    p
}

/// A random cart-pole state: position in ±5 m, any pole angle in [-pi, pi],
/// cart velocity and pole rate in ±10.
pub fn random_cartpole_state(rng: &mut impl Rng) -> CartX {
    use cartpole::state;
    let mut x = CartX::zeros();
    x[state::POS] = uniform(rng, -5.0, 5.0);
    x[state::THETA] = uniform(rng, -PI, PI);
    x[state::VEL] = uniform(rng, -10.0, 10.0);
    x[state::OMEGA] = uniform(rng, -10.0, 10.0);
    x
}

/// A random cart force in ±20 N (the model declares no bound; this is about
/// twice the weight of cart and pole).
pub fn random_cartpole_input(rng: &mut impl Rng) -> CartU {
    CartU::from([uniform(rng, -20.0, 20.0)])
}

/// The default cart-pole parameters with cart mass, pole mass and length
/// scaled by a factor uniform in [0.8, 1.2]; gravity stays at its default.
pub fn random_cartpole_parameters(rng: &mut impl Rng) -> CartP {
    use cartpole::param;
    let mut p = Cartpole::default_parameters();
    for i in [param::MASS_CART, param::MASS_POLE, param::LENGTH] {
        p[i] *= uniform(rng, 0.8, 1.2);
    }
    p
}
