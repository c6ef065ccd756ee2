//! Every in-tree model through the runtime's model checks
//! ([`kestrel::verify`]): the generated derivative kernels against central
//! finite differences at 1000 seeded points (1e-6), the values they share
//! with the value kernels (1e-14), the generated RK4 against RK4 written
//! over the generated `ode` (1e-13), its fifth-order one-step error, and
//! typed errors for bad inputs. A new model gets the same with one call.
//! Run with `--nocapture` to see the worst errors.

mod common;

use common::Vehicle;
use kestrel::verify::Checks;
use kestrel_app::models::{cartpole, quadrotor};

#[test]
fn quadrotor_passes_the_model_checks() {
    // The benchmark's shooting interval; the order check at h = 0.02 -> 0.01.
    let mut rng = common::rng(0x51_0001);
    let checks = Checks { order_step: 0.02, ..Checks::new(0.05) };
    let report = checks.run::<quadrotor::Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>(|_| {
        (
            common::random_quadrotor_state(&mut rng),
            common::random_quadrotor_input(&mut rng, Vehicle::get()),
            common::random_quadrotor_parameters(&mut rng),
        )
    });
    println!("{}", report.as_ref().map_or_else(ToString::to_string, ToString::to_string));
    report.unwrap();
}

#[test]
fn cartpole_passes_the_model_checks() {
    let mut rng = common::rng(0xC4_0001);
    let checks = Checks { order_step: 0.02, ..Checks::new(0.02) };
    let report = checks.run::<cartpole::Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>(|_| {
        (
            common::random_cartpole_state(&mut rng),
            common::random_cartpole_input(&mut rng),
            common::random_cartpole_parameters(&mut rng),
        )
    });
    println!("{}", report.as_ref().map_or_else(ToString::to_string, ToString::to_string));
    report.unwrap();
}
