//! A point-to-point OCP from a cold start, set up as a new user would:
//! drive from rest at the origin to (10, 5) m in 3 s with the steering, the
//! acceleration and the speed at their bounds for most of the way. Plain
//! Gauss-Newton SQP with full steps cycles here (the steering flips between
//! its bounds), and with the line search it creeps; the default settings
//! must reach IPOPT's optimum (`tests/data/point_to_point_ipopt.json`,
//! written by `scripts/point_to_point_ipopt.py`, IPOPT to 1e-12).

use car_controller::models::car;
use kestrel::Model;
use kestrel::sqp::{HessianApproximation, SolveReport, SqpSettings, SqpStatus};
use serde_json::Value;

fn reference() -> Value {
    let text = include_str!("data/point_to_point_ipopt.json");
    serde_json::from_str(text).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn solver(r: &Value, settings: SqpSettings) -> car::Solver {
    let n = r["N"].as_u64().unwrap() as usize;
    let params = car::Car::DEFAULT_PARAMETERS;
    let mut ocp = car::Ocp::new(n, r["step"].as_f64().unwrap(), &params, vec![car::state::SPEED], 0).unwrap();
    ocp.set_weight_diag(&numbers(&r["W_diag"])).unwrap();
    ocp.set_terminal_weight_diag(&numbers(&r["W_e_diag"])).unwrap();
    let target = numbers(&r["target"]);
    let yref: Vec<f64> = target.iter().copied().chain([0.0, 0.0]).collect();
    for k in 0..n {
        ocp.set_yref(k, &yref).unwrap();
    }
    ocp.set_yref_e(&target).unwrap();
    ocp.set_all_input_bounds(&numbers(&r["lbu"]), &numbers(&r["ubu"])).unwrap();
    let speed = numbers(&r["speed_bounds"]);
    for k in 1..=n {
        ocp.set_state_bounds(k, &speed[..1], &speed[1..]).unwrap();
    }
    ocp.set_x0(&numbers(&r["x0"])).unwrap();
    car::Solver::with_riccati(ocp, settings).unwrap()
}

/// Solves from the cold start (x_k = x0, u_k = 0) and returns the report
/// with the largest deviations from IPOPT in X and U, and the cost's.
fn solve(settings: SqpSettings) -> (SolveReport, f64, f64, f64) {
    let r = reference();
    let mut solver = solver(&r, settings);
    let report = solver.solve().unwrap();
    let rows = |v: &Value| v.as_array().unwrap().iter().map(numbers).collect::<Vec<_>>();
    let deviation =
        |a: &[Vec<f64>], b: &[f64], k: usize| a[k].iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let (xs, us) = (rows(&r["X"]), rows(&r["U"]));
    let dx = solver.states().iter().enumerate().map(|(k, x)| deviation(&xs, x.as_slice(), k)).fold(0.0, f64::max);
    let du = solver.inputs().iter().enumerate().map(|(k, u)| deviation(&us, u.as_slice(), k)).fold(0.0, f64::max);
    let cost = r["cost"].as_f64().unwrap();
    let dcost = (solver.cost() - cost).abs() / cost;
    println!(
        "{:?}, line search {}: {:?} after {} SQP iterations (exact Hessian from {:?}), shortest step {}; |dX| {dx:.1e}, |dU| {du:.1e}, cost rel {dcost:.1e}",
        solver.settings().hessian,
        solver.settings().line_search,
        report.status,
        report.sqp_iterations,
        report.exact_hessian_from,
        report.shortest_step
    );
    (report, dx, du, dcost)
}

#[test]
fn the_default_settings_reach_the_ipopt_optimum_from_a_cold_start() {
    let (report, dx, du, dcost) = solve(SqpSettings::default().with_tolerance(1e-9));
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    assert!(report.sqp_iterations <= 20, "{report:?}");
    assert!(dx <= 1e-6 && du <= 1e-6 && dcost <= 1e-8, "|dX| {dx:e}, |dU| {du:e}, cost {dcost:e}");
}

#[test]
fn plain_gauss_newton_does_not_and_says_so() {
    // Full steps: the iterates cycle; the report says the solve did not converge.
    let gauss_newton = SqpSettings { hessian: HessianApproximation::GaussNewton, ..SqpSettings::default() };
    let (report, ..) = solve(gauss_newton.clone());
    assert_eq!(report.status, SqpStatus::MaxIterations, "{report:?}");
    assert_eq!(report.exact_hessian_from, None);
    // With the line search: far from converged after 500 iterations.
    let (report, ..) = solve(SqpSettings { line_search: true, max_iter: 500, ..gauss_newton });
    assert_eq!(report.status, SqpStatus::MaxIterations, "{report:?}");
    assert!(report.residuals.max() > 1e-3, "{report:?}");
}

#[test]
fn the_exact_hessian_converges_with_full_steps_and_with_the_line_search() {
    for line_search in [false, true] {
        let settings = SqpSettings { hessian: HessianApproximation::Exact, line_search, ..SqpSettings::default() };
        let (report, dx, du, _) = solve(settings.with_tolerance(1e-9));
        assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
        assert!(dx <= 1e-6 && du <= 1e-6, "|dX| {dx:e}, |dU| {du:e}");
    }
}
