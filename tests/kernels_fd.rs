//! The generated derivative kernels against finite differences of the
//! generated value kernels, for every model, at seeded random points:
//!
//! * `ode_jacobians` (`df/dx`, `df/du`) against differences of `ode`;
//! * `rk4_sensitivities` (`a`, `b`) against differences of `rk4`;
//! * the values they return alongside against `ode` and `rk4`.
//!
//! Error measure: worst `|exact - fd| / max(1, |exact|)` over all entries
//! and points, at most [`FD_TOLERANCE`]. Run with `--nocapture` to see the
//! worst errors of both difference schemes.

mod common;

use common::{FdScheme, Sampler, Vehicle, Worst, fd_jacobian, worst_scaled_error};
use kestrel::nalgebra::SVector;
use kestrel::{Kernels, Model};
use kestrel_app::models::{cartpole, quadrotor};
use rand::rngs::StdRng;

/// Points per model and check.
const SAMPLES: usize = 1000;
/// Worst scaled difference between a generated derivative and its estimate.
const FD_TOLERANCE: f64 = 1e-6;
/// `x_next` of `rk4_sens` against `rk4`, `xdot` of `ode_jac` against `ode`.
const VALUE_TOLERANCE: f64 = 1e-14;
/// RK4 steps used for the sensitivity checks.
const QUADROTOR_STEP: f64 = 0.05;
const CARTPOLE_STEP: f64 = 0.02;

fn quadrotor_sample(rng: &mut StdRng) -> (common::QuadX, common::QuadU, common::QuadP) {
    (
        common::random_quadrotor_state(rng),
        common::random_quadrotor_input(rng, Vehicle::get()),
        common::random_quadrotor_parameters(rng),
    )
}

fn cartpole_sample(rng: &mut StdRng) -> (common::CartX, common::CartU, common::CartP) {
    (common::random_cartpole_state(rng), common::random_cartpole_input(rng), common::random_cartpole_parameters(rng))
}

/// Worst errors of one derivative block under both schemes.
#[derive(Default)]
struct Block {
    central: Worst,
    richardson: Worst,
}

impl Block {
    fn report(&self, model: &str, what: &str) {
        println!("{model:>9} {what:<18} central {}   richardson {}", self.central, self.richardson);
    }

    /// The scheme the assertion uses: plain central differences, with the
    /// step of `common::fd_step`. Richardson is reported for comparison.
    fn assert_within(&self, model: &str, what: &str) {
        assert!(
            self.central.error <= FD_TOLERANCE,
            "{model} {what}: worst scaled error vs central differences {} exceeds {FD_TOLERANCE:e}",
            self.central
        );
    }
}

fn ode_jacobians_match_fd<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    seed: u64,
    sample: Sampler<NX, NU, NP>,
) {
    let mut kernels = Kernels::<M, NX, NU, NP>::new().expect("kernels");
    let mut rng = common::rng(seed);
    let (mut dfdx, mut dfdu) = (Block::default(), Block::default());
    for i in 0..SAMPLES {
        let (x, u, p) = sample(&mut rng);
        let jac = kernels.ode_jacobians(&x, &u, &p).expect("ode_jacobians");
        for (scheme, fx, fu) in [
            (FdScheme::Central, &mut dfdx.central, &mut dfdu.central),
            (FdScheme::Richardson, &mut dfdx.richardson, &mut dfdu.richardson),
        ] {
            let by_x = fd_jacobian(|x| kernels.ode(x, &u, &p).expect("ode"), &x, scheme);
            let by_u = fd_jacobian(|u| kernels.ode(&x, u, &p).expect("ode"), &u, scheme);
            fx.record(i, worst_scaled_error(&jac.dfdx, &by_x));
            fu.record(i, worst_scaled_error(&jac.dfdu, &by_u));
        }
    }
    dfdx.report(M::NAME, "ode_jac dfdx");
    dfdu.report(M::NAME, "ode_jac dfdu");
    dfdx.assert_within(M::NAME, "dfdx");
    dfdu.assert_within(M::NAME, "dfdu");
}

fn rk4_sensitivities_match_fd<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    seed: u64,
    sample: Sampler<NX, NU, NP>,
    h: f64,
) {
    let mut kernels = Kernels::<M, NX, NU, NP>::new().expect("kernels");
    let mut rng = common::rng(seed);
    let (mut a, mut b) = (Block::default(), Block::default());
    for i in 0..SAMPLES {
        let (x, u, p) = sample(&mut rng);
        let sens = kernels.rk4_sensitivities(&x, &u, &p, h).expect("rk4_sensitivities");
        for (scheme, wa, wb) in [
            (FdScheme::Central, &mut a.central, &mut b.central),
            (FdScheme::Richardson, &mut a.richardson, &mut b.richardson),
        ] {
            let by_x = fd_jacobian(|x| kernels.rk4(x, &u, &p, h).expect("rk4"), &x, scheme);
            let by_u = fd_jacobian(|u| kernels.rk4(&x, u, &p, h).expect("rk4"), &u, scheme);
            wa.record(i, worst_scaled_error(&sens.a, &by_x));
            wb.record(i, worst_scaled_error(&sens.b, &by_u));
        }
    }
    a.report(M::NAME, &format!("rk4_sens a (h={h})"));
    b.report(M::NAME, &format!("rk4_sens b (h={h})"));
    a.assert_within(M::NAME, "rk4_sens a");
    b.assert_within(M::NAME, "rk4_sens b");
}

fn values_agree<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    seed: u64,
    sample: Sampler<NX, NU, NP>,
    h: f64,
) {
    let mut kernels = Kernels::<M, NX, NU, NP>::new().expect("kernels");
    let mut rng = common::rng(seed);
    let (mut xdot, mut x_next) = (Worst::default(), Worst::default());
    for i in 0..SAMPLES {
        let (x, u, p) = sample(&mut rng);
        let ode = kernels.ode(&x, &u, &p).expect("ode");
        let jac = kernels.ode_jacobians(&x, &u, &p).expect("ode_jacobians");
        let step = kernels.rk4(&x, &u, &p, h).expect("rk4");
        let sens = kernels.rk4_sensitivities(&x, &u, &p, h).expect("rk4_sensitivities");
        xdot.record(i, worst_scaled_error(&ode, &jac.xdot));
        x_next.record(i, worst_scaled_error(&step, &sens.x_next));
    }
    println!("{:>9} ode_jac xdot vs ode {xdot}   rk4_sens x_next vs rk4 {x_next}", M::NAME);
    assert!(xdot.error <= VALUE_TOLERANCE, "{}: ode_jac xdot differs from ode by {xdot}", M::NAME);
    assert!(x_next.error <= VALUE_TOLERANCE, "{}: rk4_sens x_next differs from rk4 by {x_next}", M::NAME);
}

#[test]
fn quadrotor_ode_jacobians_match_finite_differences() {
    ode_jacobians_match_fd::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        0x51_0001,
        quadrotor_sample,
    );
}

#[test]
fn quadrotor_rk4_sensitivities_match_finite_differences() {
    rk4_sensitivities_match_fd::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        0x51_0002,
        quadrotor_sample,
        QUADROTOR_STEP,
    );
}

#[test]
fn quadrotor_derivative_kernels_return_the_same_values() {
    values_agree::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        0x51_0003,
        quadrotor_sample,
        QUADROTOR_STEP,
    );
}

#[test]
fn cartpole_ode_jacobians_match_finite_differences() {
    ode_jacobians_match_fd::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(
        0xC4_0001,
        cartpole_sample,
    );
}

#[test]
fn cartpole_rk4_sensitivities_match_finite_differences() {
    rk4_sensitivities_match_fd::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(
        0xC4_0002,
        cartpole_sample,
        CARTPOLE_STEP,
    );
}

#[test]
fn cartpole_derivative_kernels_return_the_same_values() {
    values_agree::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(
        0xC4_0003,
        cartpole_sample,
        CARTPOLE_STEP,
    );
}

/// The difference helper itself, on a function with a known Jacobian and
/// entries of very different scales (like `1 / inertia` in the quadrotor),
/// and the error measure on wrong and NaN Jacobians.
#[test]
fn fd_helper_recovers_an_analytic_jacobian() {
    let f = |x: &SVector<f64, 3>| SVector::<f64, 2>::new(x[0].sin() * x[1].powi(3), 4e4 * x[2] + (0.5 * x[1]).exp());
    let exact = |x: &SVector<f64, 3>| {
        kestrel::nalgebra::SMatrix::<f64, 2, 3>::new(
            x[0].cos() * x[1].powi(3),
            3.0 * x[0].sin() * x[1].powi(2),
            0.0,
            0.0,
            0.5 * (0.5 * x[1]).exp(),
            4e4,
        )
    };
    let mut rng = common::rng(0xFD_0001);
    let (mut central, mut richardson) = (Worst::default(), Worst::default());
    for i in 0..1000 {
        // x2 on the scale of a quadrotor torque (N m), so that 4e4 x2 is of
        // the size of w' = tau / I: the rounding floor eps |f| / h of a
        // difference grows with |f|, not with the derivative.
        let mut x = SVector::<f64, 3>::from_fn(|_, _| common::uniform(&mut rng, -3.0, 3.0));
        x[2] *= 2e-3;
        central.record(i, worst_scaled_error(&exact(&x), &fd_jacobian(f, &x, FdScheme::Central)));
        richardson.record(i, worst_scaled_error(&exact(&x), &fd_jacobian(f, &x, FdScheme::Richardson)));
    }
    println!("analytic check: central {central}   richardson {richardson}");
    assert!(central.error <= 1e-8, "central differences: {central}");
    assert!(richardson.error <= 1e-8, "Richardson: {richardson}");
    // A wrong Jacobian is caught: one entry off by 1e-5 relative.
    let x = SVector::<f64, 3>::new(0.3, 1.7, -0.4);
    let mut wrong = exact(&x);
    wrong[(0, 1)] *= 1.0 + 1e-5;
    let (error, entry) = worst_scaled_error(&wrong, &fd_jacobian(f, &x, FdScheme::Central));
    assert!(error > FD_TOLERANCE && entry == (0, 1), "perturbation not detected: {error:e} at {entry:?}");
    // NaN is never within tolerance.
    wrong[(1, 2)] = f64::NAN;
    assert!(worst_scaled_error(&wrong, &exact(&x)).0.is_nan());
}
