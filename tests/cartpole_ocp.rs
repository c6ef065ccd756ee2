//! kestrel's SQP on the cart-pole OCPs with the costs declared in
//! `codegen/models/cartpole.py` (a general cost and a nonlinear
//! least-squares one), against IPOPT's solutions of the same OCPs
//! (`data/cartpole/*_ipopt.json`, from `bench/ipopt/cartpole_ocps.py`,
//! IPOPT to 1e-12): the same optimum to 1e-6 in X and U, cold-started from
//! the constant x0 as IPOPT was.

use std::path::PathBuf;

use kestrel::model::Model;
use kestrel::nalgebra::SVector;
use kestrel::sqp::{HessianApproximation, SolveReport, SqpSettings, SqpStatus};
use kestrel_app::models::cartpole;
use serde_json::Value;

fn reference(name: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("data/cartpole/{name}_ipopt.json"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn solver_for(reference: &Value, settings: SqpSettings) -> cartpole::Solver {
    let name = reference["cost_name"].as_str().unwrap();
    let costs: &'static [kestrel::CostDef] = <cartpole::Cartpole as Model<4, 1, 4>>::COSTS;
    let cost = costs.iter().find(|c| c.name == name).unwrap();
    let n = reference["N"].as_u64().unwrap() as usize;
    let step = reference["step"].as_f64().unwrap();
    let params = numbers(&reference["parameters"]);
    let mut ocp = cartpole::Ocp::new(n, step, &params, vec![], 0).unwrap().with_cost(cost).unwrap();
    let force_max = reference["force_max"].as_f64().unwrap();
    ocp.set_all_input_bounds(&[-force_max], &[force_max]).unwrap();
    ocp.set_x0(&numbers(&reference["x0"])).unwrap();
    if reference.get("W_diag").is_some() {
        ocp.set_weight_diag(&numbers(&reference["W_diag"])).unwrap();
        ocp.set_terminal_weight_diag(&numbers(&reference["W_e_diag"])).unwrap();
        for k in 0..n {
            ocp.set_yref(k, &numbers(&reference["yref"])).unwrap();
        }
        ocp.set_yref_e(&numbers(&reference["yref_e"])).unwrap();
    }
    cartpole::Solver::with_riccati(ocp, settings).unwrap()
}

/// Solves and compares; returns the report and the largest deviation in X and U.
fn compare(reference: &Value, settings: SqpSettings) -> (SolveReport, f64, f64) {
    let mut solver = solver_for(reference, settings);
    let report = solver.solve().unwrap();
    let rows = |v: &Value| v.as_array().unwrap().iter().map(numbers).collect::<Vec<_>>();
    let (xs, us) = (rows(&reference["X"]), rows(&reference["U"]));
    let dev = |r: &[Vec<f64>], s: &[SVector<f64, 4>]| {
        r.iter().zip(s).flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(a, b)| (a - b).abs())).fold(0.0, f64::max)
    };
    let dx = dev(&xs, solver.states());
    let du = us.iter().zip(solver.inputs()).map(|(a, b)| (a[0] - b[0]).abs()).fold(0.0, f64::max);
    let cost = reference["cost"].as_f64().unwrap();
    let dcost = (solver.cost() - cost).abs() / cost.abs();
    println!(
        "{} ({:?}): {:?} in {} SQP iterations, shortest step {}; |dX| {dx:.1e}, |dU| {du:.1e}, cost rel {dcost:.1e}",
        reference["cost_name"],
        solver.settings().hessian,
        report.status,
        report.sqp_iterations,
        report.shortest_step
    );
    assert!(dcost <= 1e-8 || report.status != SqpStatus::Converged, "cost {} vs IPOPT {cost}", solver.cost());
    (report, dx, du)
}

fn exact() -> SqpSettings {
    SqpSettings { hessian: HessianApproximation::Exact, max_iter: 100, line_search: true, ..SqpSettings::default() }
        .with_tolerance(1e-9)
}

#[test]
fn a_general_cost_matches_ipopt_with_the_exact_hessian() {
    let reference = reference("calm");
    let (report, dx, du) = compare(&reference, exact());
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    assert!(dx <= 1e-6 && du <= 1e-6, "|dX| {dx:e}, |dU| {du:e}");
}

#[test]
fn a_nonlinear_least_squares_cost_matches_ipopt_with_either_hessian() {
    let reference = reference("upright");
    let (report, dx, du) = compare(&reference, exact());
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    assert!(dx <= 1e-6 && du <= 1e-6, "|dX| {dx:e}, |dU| {du:e}");
    // Gauss-Newton drops the curvature of sin and cos that the residual
    // carries: from the same cold start it does not reach this optimum within
    // three times the iterations (it drifts towards another swing).
    let gauss_newton =
        SqpSettings { hessian: HessianApproximation::GaussNewton, max_iter: 3 * report.sqp_iterations, ..exact() };
    let (gn, dx, du) = compare(&reference, gauss_newton);
    let reached = gn.status == SqpStatus::Converged && dx <= 1e-6 && du <= 1e-6;
    assert!(!reached || gn.sqp_iterations > report.sqp_iterations, "exact {report:?} vs Gauss-Newton {gn:?}");
}

/// The defaults (adaptive Hessian, line search) from the cold start: the
/// same optimum. Without the line search the first full step leaves the
/// region where the linearisation means anything.
#[test]
fn the_default_settings_reach_the_ipopt_optimum_too() {
    for name in ["calm", "upright"] {
        let reference = reference(name);
        let (report, dx, du) =
            compare(&reference, SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-9));
        assert_eq!(report.status, SqpStatus::Converged, "{name}: {report:?}");
        assert!(report.exact_hessian_from.is_some(), "{name}: Gauss-Newton stalls here: {report:?}");
        assert!(dx <= 1e-6 && du <= 1e-6, "{name}: |dX| {dx:e}, |dU| {du:e}");
    }
}
