//! Shared helpers of the integration tests: seeded sampling of states,
//! inputs and parameters of the generated models, the vehicle spec of
//! `data/benchmark/quadrotor.toml`, and finite-difference Jacobians.
//!
//! Every test binary includes this module with `mod common;` and uses only a
//! part of it.
#![allow(dead_code)]

use std::f64::consts::PI;
use std::path::PathBuf;

use kestrel::Model;
use kestrel::nalgebra::{SMatrix, SVector};
use kestrel_app::models::cartpole::{self, Cartpole};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// One point `(x, u, p)` of a model.
pub type Point<const NX: usize, const NU: usize, const NP: usize> =
    (SVector<f64, NX>, SVector<f64, NU>, SVector<f64, NP>);
/// Draws one point of a model.
pub type Sampler<const NX: usize, const NU: usize, const NP: usize> = fn(&mut StdRng) -> Point<NX, NU, NP>;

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

/// Finite-difference schemes of [`fd_jacobian`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FdScheme {
    /// `(f(x + h e_j) - f(x - h e_j)) / 2h`, error `O(h^2)`.
    Central,
    /// `(4 D(h/2) - D(h)) / 3` of central differences `D`, error `O(h^4)`.
    Richardson,
}

/// The per-entry step `h_j = cbrt(eps) max(1, |x_j|)`, which balances the
/// `O(h^2)` truncation of a central difference against its `eps |f| / h`
/// rounding for a function and derivatives of order one. The rounding floor
/// is about `4e-11 |f_i|` absolute per entry, so a component `f_i` much larger
/// than its derivatives limits the attainable accuracy.
#[must_use]
pub fn fd_step(xj: f64) -> f64 {
    f64::EPSILON.cbrt() * xj.abs().max(1.0)
}

/// Central difference of `f` along `e_j` with nominal step `h`; divides by
/// the step actually taken, `(x_j + h) - (x_j - h)` in floating point.
fn central_column<const N: usize, const M: usize>(
    f: &mut impl FnMut(&SVector<f64, N>) -> SVector<f64, M>,
    x: &SVector<f64, N>,
    j: usize,
    h: f64,
) -> SVector<f64, M> {
    let (mut xp, mut xm) = (*x, *x);
    xp[j] += h;
    xm[j] -= h;
    let step = xp[j] - xm[j];
    (f(&xp) - f(&xm)) / step
}

/// Finite-difference Jacobian `df/dx` of `f` at `x`, with the step of
/// [`fd_step`] for every column.
pub fn fd_jacobian<const N: usize, const M: usize>(
    mut f: impl FnMut(&SVector<f64, N>) -> SVector<f64, M>,
    x: &SVector<f64, N>,
    scheme: FdScheme,
) -> SMatrix<f64, M, N> {
    let mut jac = SMatrix::<f64, M, N>::zeros();
    for j in 0..N {
        let h = fd_step(x[j]);
        let column = match scheme {
            FdScheme::Central => central_column(&mut f, x, j, h),
            FdScheme::Richardson => {
                let coarse = central_column(&mut f, x, j, h);
                let fine = central_column(&mut f, x, j, h / 2.0);
                (fine * 4.0 - coarse) / 3.0
            }
        };
        jac.set_column(j, &column);
    }
    jac
}

/// The worst entry of `|exact - approx| / max(1, |exact|)`, with its
/// `(row, column)`.
#[must_use]
pub fn worst_scaled_error<const R: usize, const C: usize>(
    exact: &SMatrix<f64, R, C>,
    approx: &SMatrix<f64, R, C>,
) -> (f64, (usize, usize)) {
    let mut worst = (0.0, (0, 0));
    for c in 0..C {
        for r in 0..R {
            let e = (exact[(r, c)] - approx[(r, c)]).abs() / exact[(r, c)].abs().max(1.0);
            if e.is_nan() || e > worst.0 {
                worst = (e, (r, c));
            }
        }
    }
    worst
}

/// A running maximum of an error over sample points, remembering where it
/// occurred.
#[derive(Debug, Clone, Copy, Default)]
pub struct Worst {
    /// Largest error seen.
    pub error: f64,
    /// Sample index of it.
    pub sample: usize,
    /// Matrix entry `(row, column)` of it.
    pub entry: (usize, usize),
}

impl Worst {
    /// Records `(error, entry)` measured at sample `sample`.
    pub fn record(&mut self, sample: usize, (error, entry): (f64, (usize, usize))) {
        if error.is_nan() || error > self.error {
            *self = Self { error, sample, entry };
        }
    }
}

impl core::fmt::Display for Worst {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:.3e} (sample {}, entry {:?})", self.error, self.sample, self.entry)
    }
}
