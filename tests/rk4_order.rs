//! The generated RK4 step is the classic fourth-order method over the
//! generated dynamics:
//!
//! * it equals a hand-written RK4 step over the generated `ode`;
//! * its one-step (local) error against a fine reference integration is
//!   `O(h^5)`: halving `h` divides it by about 32.

mod common;

use common::{Point, Sampler, Vehicle, Worst, uniform, worst_scaled_error};
use kestrel::nalgebra::SVector;
use kestrel::{Kernels, Model};
use kestrel_app::models::{cartpole, quadrotor};
use rand::rngs::StdRng;

/// Substeps of the reference integration over one step.
const REFERENCE_SUBSTEPS: usize = 1000;
/// Step pairs `(h, h / 2)`; the first is asserted, the others are printed.
const ASSERTED_STEP: f64 = 0.02;
const PRINTED_STEPS: [f64; 3] = [0.08, 0.04, 0.01];
/// Accepted range of `error(h) / error(h / 2)` (32 for an exact `h^5` law).
const RATIO_RANGE: (f64, f64) = (24.0, 40.0);
/// Generated against hand-written RK4, relative to `max(1, |x+|)`.
const HAND_RK4_TOLERANCE: f64 = 1e-13;

/// `x + h/6 (k1 + 2 k2 + 2 k3 + k4)` over the generated `ode`.
fn hand_rk4<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> SVector<f64, NX> {
    let mut f = |x: &SVector<f64, NX>| kernels.ode(x, u, p).expect("ode");
    let k1 = f(x);
    let k2 = f(&(x + k1 * (h / 2.0)));
    let k3 = f(&(x + k2 * (h / 2.0)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// [`REFERENCE_SUBSTEPS`] hand-written RK4 steps of `h / REFERENCE_SUBSTEPS`:
/// global error `O(h^5 / REFERENCE_SUBSTEPS^4)`, far below the one-step error
/// of the step under test.
fn reference<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> SVector<f64, NX> {
    let dt = h / REFERENCE_SUBSTEPS as f64;
    (0..REFERENCE_SUBSTEPS).fold(*x, |x, _| hand_rk4(kernels, &x, u, p, dt))
}

/// Largest absolute entry of the one-step error of the generated `rk4`.
fn one_step_error<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    kernels: &mut Kernels<M, NX, NU, NP>,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
    p: &SVector<f64, NP>,
    h: f64,
) -> f64 {
    let step = kernels.rk4(x, u, p, h).expect("rk4");
    (step - reference(kernels, x, u, p, h)).amax()
}

/// Prints the error ratios of every step pair at each point and asserts the
/// one of [`ASSERTED_STEP`].
fn check_order<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(points: &[Point<NX, NU, NP>]) {
    let mut kernels = Kernels::<M, NX, NU, NP>::new().expect("kernels");
    let mut steps = vec![ASSERTED_STEP];
    steps.extend(PRINTED_STEPS);
    steps.sort_by(f64::total_cmp);
    let mut failures = Vec::new();
    for (i, (x, u, p)) in points.iter().enumerate() {
        let mut line = format!("{:>9} point {i}:", M::NAME);
        for &h in steps.iter().rev() {
            let (coarse, fine) =
                (one_step_error(&mut kernels, x, u, p, h), one_step_error(&mut kernels, x, u, p, h / 2.0));
            let ratio = coarse / fine;
            line += &format!("  h={h}: err {coarse:.2e} -> {fine:.2e} ratio {ratio:.2}");
            if h == ASSERTED_STEP && !(RATIO_RANGE.0..=RATIO_RANGE.1).contains(&ratio) {
                failures.push(format!("point {i}: error ratio {ratio} for h = {h} -> {}", h / 2.0));
            }
        }
        println!("{line}");
    }
    assert!(failures.is_empty(), "{}: RK4 is not fourth order: {failures:#?}", M::NAME);
}

/// Hovering-ish quadrotor points: any attitude, rates in ±3 rad/s, thrust
/// within ±20 % of hover and torques within 20 % of their bounds.
fn moderate_quadrotor_points(rng: &mut StdRng, n: usize) -> Vec<(common::QuadX, common::QuadU, common::QuadP)> {
    let vehicle = Vehicle::get();
    let (_, hi) = vehicle.input_bounds();
    (0..n)
        .map(|_| {
            let mut x = common::random_quadrotor_state(rng);
            for i in quadrotor::state::WX..=quadrotor::state::WZ {
                x[i] = uniform(rng, -3.0, 3.0);
            }
            let mut u = vehicle.hover();
            u[quadrotor::input::FZ] *= uniform(rng, 0.8, 1.2);
            for i in quadrotor::input::TX..=quadrotor::input::TZ {
                u[i] = uniform(rng, -0.2, 0.2) * hi[i];
            }
            (x, u, common::random_quadrotor_parameters(rng))
        })
        .collect()
}

/// Cart-pole points with any angle, rates in ±2 and force in ±5 N.
fn moderate_cartpole_points(rng: &mut StdRng, n: usize) -> Vec<(common::CartX, common::CartU, common::CartP)> {
    (0..n)
        .map(|_| {
            let mut x = common::random_cartpole_state(rng);
            x[cartpole::state::VEL] = uniform(rng, -2.0, 2.0);
            x[cartpole::state::OMEGA] = uniform(rng, -2.0, 2.0);
            (x, common::CartU::from([uniform(rng, -5.0, 5.0)]), common::random_cartpole_parameters(rng))
        })
        .collect()
}

#[test]
fn quadrotor_rk4_one_step_error_is_fifth_order() {
    let points = moderate_quadrotor_points(&mut common::rng(0x0D_0001), 5);
    check_order::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(&points);
}

#[test]
fn cartpole_rk4_one_step_error_is_fifth_order() {
    let points = moderate_cartpole_points(&mut common::rng(0x0D_0002), 5);
    check_order::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(&points);
}

fn generated_equals_hand_rk4<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    seed: u64,
    sample: Sampler<NX, NU, NP>,
    h: f64,
) {
    let mut kernels = Kernels::<M, NX, NU, NP>::new().expect("kernels");
    let mut rng = common::rng(seed);
    let mut worst = Worst::default();
    for i in 0..1000 {
        let (x, u, p) = sample(&mut rng);
        let generated = kernels.rk4(&x, &u, &p, h).expect("rk4");
        let hand = hand_rk4(&mut kernels, &x, &u, &p, h);
        worst.record(i, worst_scaled_error(&hand, &generated));
    }
    println!("{:>9} generated rk4 vs hand-written RK4 (h={h}): {worst}", M::NAME);
    assert!(worst.error <= HAND_RK4_TOLERANCE, "{}: generated rk4 differs from classic RK4 by {worst}", M::NAME);
}

#[test]
fn quadrotor_rk4_is_classic_rk4_over_the_generated_ode() {
    generated_equals_hand_rk4::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(
        0x0D_0003,
        |rng| {
            let vehicle = Vehicle::get();
            (
                common::random_quadrotor_state(rng),
                common::random_quadrotor_input(rng, vehicle),
                common::random_quadrotor_parameters(rng),
            )
        },
        0.05,
    );
}

#[test]
fn cartpole_rk4_is_classic_rk4_over_the_generated_ode() {
    generated_equals_hand_rk4::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(
        0x0D_0004,
        |rng| {
            (
                common::random_cartpole_state(rng),
                common::random_cartpole_input(rng),
                common::random_cartpole_parameters(rng),
            )
        },
        0.02,
    );
}
