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

/// The quadrotor's path constraint (the tilt row) against central finite
/// differences of its own value at 1000 seeded points, in x and in u.
#[test]
fn quadrotor_path_constraint_jacobians_match_finite_differences() {
    use kestrel::nalgebra::{SMatrix, SVector};
    use kestrel::verify::{fd_jacobian, worst_scaled_error};
    use kestrel::{Model, PathConstraintValues};
    const NX: usize = quadrotor::NX;
    const NU: usize = quadrotor::NU;
    const NH: usize = <quadrotor::Quadrotor as Model<NX, NU, { quadrotor::NP }>>::CONSTRAINTS.len();
    assert_eq!(NH, 1, "the quadrotor declares the tilt row");
    let mut rng = common::rng(0x51_0002);
    let mut kernels = quadrotor::Kernels::new().unwrap();
    let mut values = PathConstraintValues::new(NH, NX, NU);
    let (mut worst_x, mut worst_u) = (0.0f64, 0.0f64);
    for _ in 0..1000 {
        let x = common::random_quadrotor_state(&mut rng);
        let u = common::random_quadrotor_input(&mut rng, Vehicle::get());
        let p = common::random_quadrotor_parameters(&mut rng);
        kernels.constraints_into(&x, &u, &p, &mut values).unwrap();
        let (dhdx, dhdu) = (
            SMatrix::<f64, NH, NX>::from_column_slice(values.dhdx.as_slice()),
            SMatrix::<f64, NH, NU>::from_column_slice(values.dhdu.as_slice()),
        );
        // The value itself: the world-z component of the body z axis.
        let expected = 1.0 - 2.0 * (x[quadrotor::state::QX].powi(2) + x[quadrotor::state::QY].powi(2));
        assert!((values.h[0] - expected).abs() <= 1e-14, "tilt row value {} vs {expected}", values.h[0]);
        let mut scratch = PathConstraintValues::new(NH, NX, NU);
        let mut at = |x: &SVector<f64, NX>, u: &SVector<f64, NU>| -> Result<SVector<f64, NH>, kestrel::ModelError> {
            kernels.constraints_into(x, u, &p, &mut scratch)?;
            Ok(SVector::from_column_slice(scratch.h.as_slice()))
        };
        let fd_x = fd_jacobian(|x| at(x, &u), &x).unwrap();
        let fd_u = fd_jacobian(|u| at(&x, u), &u).unwrap();
        worst_x = worst_x.max(worst_scaled_error(&dhdx, &fd_x).0);
        worst_u = worst_u.max(worst_scaled_error(&dhdu, &fd_u).0);
    }
    println!("tilt row: worst scaled error dh/dx {worst_x:.2e}, dh/du {worst_u:.2e}");
    assert!(worst_x <= 1e-6 && worst_u <= 1e-6, "dh/dx {worst_x:e}, dh/du {worst_u:e}");
}

#[test]
fn lag_augmented_quadrotor_passes_the_model_checks() {
    use kestrel_app::models::quadrotor_lag;
    let mut rng = common::rng(0x1A_0001);
    let checks = Checks { order_step: 0.02, ..Checks::new(0.05) };
    let report = checks
        .run::<quadrotor_lag::QuadrotorLag, { quadrotor_lag::NX }, { quadrotor_lag::NU }, { quadrotor_lag::NP }>(
            |_| {
                let mut x = kestrel::nalgebra::SVector::<f64, { quadrotor_lag::NX }>::zeros();
                x.fixed_rows_mut::<{ quadrotor::NX }>(0).copy_from(&common::random_quadrotor_state(&mut rng));
                x.fixed_rows_mut::<{ quadrotor::NU }>(quadrotor::NX)
                    .copy_from(&common::random_quadrotor_input(&mut rng, Vehicle::get()));
                let mut p = kestrel::nalgebra::SVector::<f64, { quadrotor_lag::NP }>::zeros();
                p.fixed_rows_mut::<{ quadrotor::NP }>(0).copy_from(&common::random_quadrotor_parameters(&mut rng));
                // Lags from 20 to 50 ms: the order check's 20 ms step stays
                // within RK4's accurate range of h / tau.
                p[quadrotor_lag::param::MOTOR_TAU] = common::uniform(&mut rng, 0.02, 0.05);
                (x, common::random_quadrotor_input(&mut rng, Vehicle::get()), p)
            },
        );
    println!("{}", report.as_ref().map_or_else(ToString::to_string, ToString::to_string));
    report.unwrap();
}
