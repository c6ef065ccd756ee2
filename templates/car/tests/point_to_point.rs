//! A point-to-point OCP from a cold start, as a new user would set it up.

use car_controller::models::car;
use kestrel::Model;
use kestrel::sqp::{HessianApproximation, SqpSettings, SqpStatus};

fn solver(settings: SqpSettings) -> car::Solver {
    let params = car::Car::DEFAULT_PARAMETERS;
    let mut ocp = car::Ocp::new(30, 0.1, &params, vec![car::state::SPEED], 0).unwrap();
    ocp.set_weight_diag(&[1.0, 1.0, 0.1, 0.1, 0.1, 0.1]).unwrap();
    ocp.set_terminal_weight_diag(&[100.0, 100.0, 10.0, 10.0]).unwrap();
    for k in 0..30 {
        ocp.set_yref(k, &[10.0, 5.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
    }
    ocp.set_yref_e(&[10.0, 5.0, 0.0, 0.0]).unwrap();
    ocp.set_all_input_bounds(&[-2.0, -0.4], &[2.0, 0.4]).unwrap();
    for k in 1..=30 {
        ocp.set_state_bounds(k, &[0.0], &[4.0]).unwrap();
    }
    ocp.set_x0(&[0.0, 0.0, 0.0, 0.0]).unwrap();
    car::Solver::with_riccati(ocp, settings).unwrap()
}

#[test]
fn explore() {
    for (name, settings) in [
        ("gn full", SqpSettings { hessian: HessianApproximation::GaussNewton, ..SqpSettings::default() }),
        ("adaptive full", SqpSettings { hessian: HessianApproximation::Adaptive, ..SqpSettings::default() }),
        ("adaptive ls", SqpSettings { hessian: HessianApproximation::Adaptive, line_search: true, ..SqpSettings::default() }),
        ("gn ls", SqpSettings { line_search: true, max_iter: 3000, ..SqpSettings::default() }.with_tolerance(1e-5)),
        ("exact full", SqpSettings { hessian: HessianApproximation::Exact, ..SqpSettings::default() }),
        ("exact ls", SqpSettings { hessian: HessianApproximation::Exact, line_search: true, max_iter: 3000, ..SqpSettings::default() }.with_tolerance(1e-5)),
    ] {
        let mut s = solver(settings);
        let r = s.solve();
        match r {
            Ok(r) => println!("{name}: {:?} {} it (exact from {:?}), shortest {}, cost {}, res {:?}", r.status, r.sqp_iterations, r.exact_hessian_from, r.shortest_step, s.cost(), r.residuals.max()),
            Err(e) => println!("{name}: error {e}"),
        }
        let _ = SqpStatus::Converged;
    }
}
