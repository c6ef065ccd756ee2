//! SQP and SQP-RTI behaviour of the solver beyond the acados reference
//! vectors of `tests/reference_vectors.rs`: RTI at its fixed point, shifting
//! the warm start, typed errors for bad data (and a clean recovery after
//! each), infeasible QPs, the Clarabel engine being set up once, and the KKT
//! conditions at convergence checked independently of the solver's own
//! multipliers.

use std::path::PathBuf;

use kestrel::nalgebra::SVector;
use kestrel::ocp::{OcpError, SoftPenalty, SoftRow, SoftRows};
use kestrel::qp::QpError;
use kestrel::qp::clarabel::{ClarabelQp, ClarabelSettings};
use kestrel::sqp::{SolverError, SqpSettings, SqpStatus};
use kestrel_app::benchmark::{NY, NY_E, QuadrotorOcpConfig, TERMINAL_STATES, default_parameters};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor::{self, input, param, state};
use kestrel_app::spec::BenchmarkSpec;

const NX: usize = quadrotor::NX;
const NU: usize = quadrotor::NU;
const NP: usize = quadrotor::NP;
/// One parameter short, for the length errors.
const NP_SHORT: usize = NP - 1;
/// One parameter too many.
const NP_LONG: usize = NP + 1;
const INF: f64 = f64::INFINITY;

type X = SVector<f64, NX>;
type U = SVector<f64, NU>;

const LINE: &str = "line_t0.50_nominal.json";
const CIRCLE: &str = "circle_t4.00_offset.json";
const LEMNISCATE: &str = "lemniscate_t3.00_offset.json";
const SATURATED: &str = "circle_t0.50_saturated.json";
const REFERENCES: [&str; 4] = [LINE, CIRCLE, LEMNISCATE, SATURATED];

fn reference_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/reference").join(name)
}

fn reference(name: &str) -> Instance {
    Instance::load(&reference_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// The benchmark OCP's numbers as the reference file states them.
fn config(instance: &Instance) -> QuadrotorOcpConfig {
    let defaults =
        QuadrotorOcpConfig { params: default_parameters(), ..QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin()) };
    defaults.with_instance(instance).expect("reference vector has the benchmark's dimensions")
}

/// Hover at the initial position, level attitude (the reference tests' cold start).
fn hover(instance: &Instance) -> (X, U) {
    let mut x = X::zeros();
    x.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
    x[state::QW] = 1.0;
    (x, U::from(config(instance).hover_input()))
}

fn cold_start(solver: &mut quadrotor::Solver, instance: &Instance) {
    let (x, u) = hover(instance);
    solver.set_constant_guess(&x, &u).unwrap();
}

fn solver_for(instance: &Instance, settings: SqpSettings) -> quadrotor::Solver {
    let mut ocp = config(instance).build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let mut solver = quadrotor::Solver::with_clarabel(ocp, settings).unwrap();
    cold_start(&mut solver, instance);
    solver
}

/// The benchmark OCP built by hand exactly as `QuadrotorOcpConfig::build`
/// does, but with box bounds on the states `idxbx` and `ng` general
/// constraints (all without bounds until set).
fn constrained_ocp(instance: &Instance, idxbx: Vec<usize>, ng: usize) -> quadrotor::Ocp {
    let cfg = config(instance);
    let mut ocp = quadrotor::Ocp::new(cfg.horizon, cfg.step, &cfg.params, idxbx, ng).unwrap();
    let mut vx_e = [0.0; NY_E * NX];
    for (row, &s) in TERMINAL_STATES.iter().enumerate() {
        vx_e[s * NY_E + row] = 1.0;
    }
    let mut w_e = [0.0; NY_E * NY_E];
    for (i, w) in cfg.w_e_diag.iter().enumerate() {
        w_e[i * NY_E + i] = *w;
    }
    ocp.set_terminal_cost(NY_E, &vx_e, &w_e).unwrap();
    ocp.set_weight_diag(&cfg.w_diag).unwrap();
    ocp.set_all_input_bounds(&cfg.lbu, &cfg.ubu).unwrap();
    instance.apply(&mut ocp).unwrap();
    ocp
}

fn constrained_solver(ocp: quadrotor::Ocp, instance: &Instance, settings: SqpSettings) -> quadrotor::Solver {
    let mut solver = quadrotor::Solver::with_clarabel(ocp, settings).unwrap();
    cold_start(&mut solver, instance);
    solver
}

fn tight() -> SqpSettings {
    SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-10)
}

fn max_diff<const N: usize>(a: &[SVector<f64, N>], b: &[SVector<f64, N>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(a, b)| (a - b).amax()).fold(0.0, f64::max)
}

fn rows<const N: usize>(v: &[Vec<f64>]) -> Vec<SVector<f64, N>> {
    v.iter().map(|r| SVector::from_column_slice(r)).collect()
}

/// A converged solution.
#[derive(Debug, Clone)]
struct Solution {
    x: Vec<X>,
    u: Vec<U>,
    cost: f64,
}

fn snapshot(solver: &quadrotor::Solver) -> Solution {
    Solution { x: solver.states().to_vec(), u: solver.inputs().to_vec(), cost: solver.cost() }
}

/// Solves `instance` to 1e-10 with a fresh solver and checks it against acados.
fn fresh_solution(instance: &Instance) -> Solution {
    let mut solver = solver_for(instance, tight());
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    let solution = snapshot(&solver);
    assert!(max_diff(&solution.x, &rows(instance.x.as_ref().unwrap())) <= 1e-6);
    solution
}

fn assert_same_solution(solver: &quadrotor::Solver, expected: &Solution, tol: f64, what: &str) {
    let dx = max_diff(solver.states(), &expected.x);
    let du = max_diff(solver.inputs(), &expected.u);
    let dcost = (solver.cost() - expected.cost).abs() / expected.cost.abs();
    assert!(dx <= tol && du <= tol && dcost <= tol, "{what}: |dX| {dx:e}, |dU| {du:e}, cost rel {dcost:e}");
}

// ---------------------------------------------------------------------------
// RTI

#[test]
fn rti_started_at_the_converged_solution_stays_there() {
    let instance = reference(LINE);
    let mut solver = solver_for(&instance, tight());
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    let star = snapshot(&solver);
    assert!(max_diff(&star.x, &rows(instance.x.as_ref().unwrap())) <= 1e-6);
    for round in 0..5 {
        let prepared = solver.prepare().unwrap();
        assert_eq!(prepared.status, SqpStatus::RtiStep);
        assert_eq!((prepared.sqp_iterations, prepared.qp_iterations), (0, 0));
        assert!(prepared.residuals.max() <= 1e-9, "round {round}: residuals {:?}", prepared.residuals);
        let fed = solver.feedback(&instance.x0).unwrap();
        assert_eq!(fed.status, SqpStatus::RtiStep);
        assert_eq!(fed.sqp_iterations, 1);
        assert!(fed.qp_iterations > 0);
        let dx = max_diff(solver.states(), &star.x);
        let du = max_diff(solver.inputs(), &star.u);
        assert!(dx < 1e-8 && du < 1e-8, "round {round}: RTI moved the solution by |dX| {dx:e}, |dU| {du:e}");
    }
    let after = solver.prepare().unwrap();
    assert!(after.residuals.max() <= 1e-9, "residuals after the RTI steps {:?}", after.residuals);
    assert!(solver.residuals().max() <= 1e-9);
    // A full SQP from here is (almost) already converged.
    let again = solver.solve().unwrap();
    assert_eq!(again.status, SqpStatus::Converged);
    assert!(again.sqp_iterations <= 2, "{again:?}");
}

#[test]
fn rti_iterations_with_a_fixed_x0_converge_to_the_sqp_solution() {
    // With x̂ fixed, prepare + feedback is one full-step Gauss-Newton SQP iteration.
    for name in [LINE, CIRCLE] {
        let instance = reference(name);
        let star = fresh_solution(&instance);
        let mut solver = solver_for(&instance, SqpSettings::default());
        for _ in 0..40 {
            solver.prepare().unwrap();
            solver.feedback(&instance.x0).unwrap();
        }
        assert_same_solution(&solver, &star, 1e-8, name);
        assert!(solver.prepare().unwrap().residuals.max() <= 1e-9);
    }
}

#[test]
fn levenberg_marquardt_shortens_the_steps_but_not_the_solution() {
    // The damping changes the QP's Hessian, not the NLP: SQP with it
    // converges to the undamped solution, and an RTI step from the same
    // start moves the states less.
    let instance = reference(LINE);
    let star = fresh_solution(&instance);
    // Slowly: on the states, h λ also damps the torques through the rate
    // dynamics' large gain (1 / inertia), so the contraction is slow there.
    let damped = |lambda| SqpSettings { levenberg_marquardt: lambda, max_iter: 1000, ..tight() };
    let mut solver = solver_for(&instance, damped(1e-3).with_tolerance(1e-9));
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    // The inputs and the cost agree closely; the states to what a torque
    // difference of 1e-8 N m makes of them over the horizon.
    let (du, dx) = (max_diff(solver.inputs(), &star.u), max_diff(solver.states(), &star.x));
    let dcost = (solver.cost() - star.cost).abs() / star.cost;
    assert!(du <= 1e-7 && dx <= 1e-4 && dcost <= 1e-10, "damped SQP: |dU| {du:e}, |dX| {dx:e}, cost rel {dcost:e}");

    let first_step = |settings: SqpSettings| {
        let mut solver = solver_for(&instance, settings);
        let (x, u) = (solver.states().to_vec(), solver.inputs().to_vec());
        solver.prepare().unwrap();
        solver.feedback(&instance.x0).unwrap();
        (max_diff(solver.states(), &x), max_diff(solver.inputs(), &u))
    };
    // The step is shorter in the (x, u) norm λ weighs: from the cold start
    // its states move a third as far (the inputs may then move more).
    let (full, short) = (first_step(tight()), first_step(damped(1.0)));
    assert!(short.0 < 0.5 * full.0, "first RTI step (|dX|, |dU|): {short:?} damped against {full:?} undamped");
}

// ---------------------------------------------------------------------------
// Shifting

fn solved(name: &str) -> (Instance, quadrotor::Solver, Solution) {
    let instance = reference(name);
    let mut solver = solver_for(&instance, tight());
    assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
    let solution = snapshot(&solver);
    (instance, solver, solution)
}

#[test]
fn shift_by_one_step_moves_stage_k_plus_1_to_k_exactly() {
    let (instance, mut solver, before) = solved(CIRCLE);
    let (h, n) = (instance.step.unwrap(), instance.horizon());
    solver.shift(h).unwrap();
    let (xs, us) = (solver.states(), solver.inputs());
    assert_eq!((xs.len(), us.len()), (n + 1, n));
    for (k, (x, next)) in xs[..n].iter().zip(&before.x[1..]).enumerate() {
        assert_eq!(x, next, "state node {k}");
    }
    assert_eq!(xs[n], before.x[n], "last state node is held");
    for (k, (u, next)) in us[..n - 1].iter().zip(&before.u[1..]).enumerate() {
        assert_eq!(u, next, "input node {k}");
    }
    assert_eq!(us[n - 1], before.u[n - 1], "last input node is held");

    // Two more whole steps at once.
    let once = snapshot(&solver);
    solver.shift(2.0 * h).unwrap();
    for k in 0..=n {
        assert_eq!(solver.states()[k], once.x[(k + 2).min(n)], "state node {k} after shift(2h)");
    }
    for k in 0..n {
        assert_eq!(solver.inputs()[k], once.u[(k + 2).min(n - 1)], "input node {k} after shift(2h)");
    }
    // Past the end of the horizon every node takes the last one.
    solver.shift(100.0 * h).unwrap();
    assert!(solver.states().iter().all(|x| *x == before.x[n]));
    assert!(solver.inputs().iter().all(|u| *u == before.u[n - 1]));
}

#[test]
fn shift_by_a_fraction_of_a_step_interpolates_linearly() {
    let (instance, mut solver, before) = solved(LEMNISCATE);
    let (h, n) = (instance.step.unwrap(), instance.horizon());
    let theta = 0.2;
    solver.shift(theta * h).unwrap();
    let tol = 1e-14;
    for k in 0..n {
        let expected = before.x[k] * (1.0 - theta) + before.x[k + 1] * theta;
        let err = (solver.states()[k] - expected).amax();
        assert!(err <= tol * (1.0 + expected.amax()), "state node {k}: {err:e}");
    }
    // The last nodes are held (to round-off: they are blended with themselves).
    let err = (solver.states()[n] - before.x[n]).amax();
    assert!(err <= tol * (1.0 + before.x[n].amax()), "last state node moved by {err:e}");
    for k in 0..n - 1 {
        let expected = before.u[k] * (1.0 - theta) + before.u[k + 1] * theta;
        let err = (solver.inputs()[k] - expected).amax();
        assert!(err <= tol * (1.0 + expected.amax()), "input node {k}: {err:e}");
    }
    let err = (solver.inputs()[n - 1] - before.u[n - 1]).amax();
    assert!(err <= tol * (1.0 + before.u[n - 1].amax()), "last input node moved by {err:e}");

    // shift(0) is the identity; 1.5 steps blends nodes k+1 and k+2.
    let mid = snapshot(&solver);
    solver.shift(0.0).unwrap();
    assert_eq!(solver.states(), &mid.x[..]);
    assert_eq!(solver.inputs(), &mid.u[..]);
    solver.shift(1.5 * h).unwrap();
    for k in 0..=n {
        let expected = mid.x[(k + 1).min(n)] * 0.5 + mid.x[(k + 2).min(n)] * 0.5;
        assert!((solver.states()[k] - expected).amax() <= tol * (1.0 + expected.amax()), "node {k}");
    }
}

#[test]
fn shift_rejects_negative_and_non_finite_dt() {
    let (instance, mut solver, before) = solved(LINE);
    let h = instance.step.unwrap();
    for dt in [-h, -1e-300, f64::NAN, INF, -INF] {
        match solver.shift(dt) {
            Err(SolverError::Settings(message)) => assert!(message.contains("dt"), "{message}"),
            other => panic!("shift({dt}) gave {other:?}"),
        }
        assert_eq!(solver.states(), &before.x[..], "shift({dt}) changed the states");
        assert_eq!(solver.inputs(), &before.u[..], "shift({dt}) changed the inputs");
    }
    // Still usable: a shifted RTI step from the predicted state succeeds.
    solver.shift(h).unwrap();
    solver.prepare().unwrap();
    let x0 = solver.states()[0];
    let report = solver.feedback(x0.as_slice()).unwrap();
    assert_eq!(report.status, SqpStatus::RtiStep);
}

// ---------------------------------------------------------------------------
// Bad input

/// After an error, a cold-started solve still gives the fresh solver's answer.
fn assert_recovers(solver: &mut quadrotor::Solver, instance: &Instance, good: &Solution, after: &str) {
    cold_start(solver, instance);
    let report = solver.solve().unwrap_or_else(|e| panic!("after {after}: {e}"));
    assert_eq!(report.status, SqpStatus::Converged, "after {after}: {report:?}");
    assert_same_solution(solver, good, 1e-9, after);
}

/// `$call` on the solver's OCP must fail with an error matching `$pattern`
/// whose message names `$field`; the solver must then solve as before.
macro_rules! rejects {
    ($solver:ident, $instance:ident, $good:ident, $call:expr, $pattern:pat $(if $guard:expr)?, $field:expr) => {{
        let what = stringify!($call);
        let call = $call;
        let err: OcpError = call($solver.ocp_mut()).expect_err(what);
        assert!(matches!(err, $pattern $(if $guard)?), "{what}: got {err:?}");
        let message = err.to_string();
        assert!(message.contains(&format!("`{}`", $field)), "{what}: message {message:?} does not name {}", $field);
        assert_recovers(&mut $solver, &$instance, &$good, what);
    }};
}

#[test]
fn bad_problem_data_gives_typed_errors_naming_the_field() {
    type Ocp = quadrotor::Ocp;
    let instance = reference(LINE);
    let good = fresh_solution(&instance);
    let mut solver = solver_for(&instance, tight());
    assert_recovers(&mut solver, &instance, &good, "nothing");
    let cfg = config(&instance);
    let (n, x0, y) = (instance.horizon(), instance.x0.clone(), instance.yref[0].clone());
    let with = |v: &[f64], i: usize, value: f64| {
        let mut v = v.to_vec();
        v[i] = value;
        v
    };
    let p = default_parameters();

    // Wrong dimensions.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_x0(&x0[..12]),
        OcpError::Dimension { field: "x0", stage: None, expected: 13, got: 12 },
        "x0"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_x0(&[x0.as_slice(), &[0.0]].concat()),
        OcpError::Dimension { field: "x0", stage: None, expected: 13, got: 14 },
        "x0"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref(3, &y[..NY - 1]),
        OcpError::Dimension { field: "yref", stage: Some(3), expected: NY, got: 16 },
        "yref"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref_e(&x0),
        OcpError::Dimension { field: "yref_e", stage: None, expected: NY_E, got: 13 },
        "yref_e"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_parameters(2, &p[..NP - 1]),
        OcpError::Dimension { field: "parameters", stage: Some(2), expected: NP, got: NP_SHORT },
        "parameters"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_all_parameters(&[p.as_slice(), &[1.0]].concat()),
        OcpError::Dimension { field: "parameters", stage: None, expected: NP, got: NP_LONG },
        "parameters"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(0, &cfg.lbu[..3], &cfg.ubu),
        OcpError::Dimension { field: "lbu", stage: Some(0), expected: NU, got: 3 },
        "lbu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_all_input_bounds(&cfg.lbu, &[cfg.ubu.as_slice(), &[1.0]].concat()),
        OcpError::Dimension { field: "ubu", stage: Some(0), expected: NU, got: 5 },
        "ubu"
    );
    // The benchmark OCP has no state bounds and no general constraints.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_state_bounds(1, &[0.0], &[1.0]),
        OcpError::Dimension { field: "lbx", stage: Some(1), expected: 0, got: 1 },
        "lbx"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_general_bounds(0, &[0.0], &[1.0]),
        OcpError::Dimension { field: "lg", stage: Some(0), expected: 0, got: 1 },
        "lg"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_general_constraints(&[1.0; NX], &[]),
        OcpError::Dimension { field: "C", stage: None, expected: 0, got: 13 },
        "C"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_weight_diag(&cfg.w_diag[..NY - 1]),
        OcpError::Dimension { field: "W_diag", stage: None, expected: NY, got: 16 },
        "W_diag"
    );

    // NaN and infinities.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_x0(&with(&x0, 4, f64::NAN)),
        OcpError::NonFinite { field: "x0", stage: None, index: 4, value } if value.is_nan(),
        "x0"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_x0(&with(&x0, 7, INF)),
        OcpError::NonFinite { field: "x0", stage: None, index: 7, value: INF },
        "x0"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_x0(&with(&x0, 0, -INF)),
        OcpError::NonFinite { field: "x0", stage: None, index: 0, value: f64::NEG_INFINITY },
        "x0"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref(5, &with(&y, 13, f64::NAN)),
        OcpError::NonFinite { field: "yref", stage: Some(5), index: 13, value } if value.is_nan(),
        "yref"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref(n - 1, &with(&y, 2, INF)),
        OcpError::NonFinite { field: "yref", stage: Some(19), index: 2, value: INF },
        "yref"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref_e(&with(&instance.yref_e, 6, f64::NAN)),
        OcpError::NonFinite { field: "yref_e", stage: None, index: 6, .. },
        "yref_e"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_parameters(0, &with(&p, param::MASS, f64::NAN)),
        OcpError::NonFinite { field: "parameters", stage: Some(0), index: param::MASS, .. },
        "parameters"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_all_parameters(&with(&p, param::GRAVITY, INF)),
        OcpError::NonFinite { field: "parameters", stage: None, index: param::GRAVITY, value: INF },
        "parameters"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(0, &with(&cfg.lbu, input::TX, f64::NAN), &cfg.ubu),
        OcpError::NonFinite { field: "lbu/ubu", stage: Some(0), index: input::TX, .. },
        "lbu/ubu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(1, &with(&cfg.lbu, input::FZ, INF), &cfg.ubu),
        OcpError::NonFinite { field: "lbu/ubu", stage: Some(1), index: input::FZ, value: INF },
        "lbu/ubu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(2, &cfg.lbu, &with(&cfg.ubu, input::TZ, -INF)),
        OcpError::NonFinite { field: "lbu/ubu", stage: Some(2), index: input::TZ, .. },
        "lbu/ubu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_weight_diag(&with(&cfg.w_diag, 0, f64::NAN)),
        OcpError::NonFinite { field: "W_diag", index: 0, .. },
        "W_diag"
    );

    // Lower bound above upper bound.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(4, &with(&cfg.lbu, input::FZ, 0.5), &with(&cfg.ubu, input::FZ, 0.4)),
        OcpError::Bounds { field: "lbu/ubu", stage: Some(4), index: input::FZ, lower: 0.5, upper: 0.4 },
        "lbu/ubu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_all_input_bounds(&with(&cfg.lbu, input::TY, 0.01), &cfg.ubu),
        OcpError::Bounds { field: "lbu/ubu", stage: Some(0), index: input::TY, .. },
        "lbu/ubu"
    );

    // Stages out of range.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_yref(n, &y),
        OcpError::Stage { field: "yref", stage: 20, last: 19 },
        "yref"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_parameters(n + 5, &p),
        OcpError::Stage { field: "parameters", stage: 25, last: 19 },
        "parameters"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_input_bounds(n, &cfg.lbu, &cfg.ubu),
        OcpError::Stage { field: "lbu", stage: 20, last: 19 },
        "lbu"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_state_bounds(n + 1, &[], &[]),
        OcpError::Stage { field: "lbx", stage: 21, last: 20 },
        "lbx"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_state_bounds(0, &[], &[]),
        OcpError::Invalid { field: "lbx", .. },
        "lbx"
    );
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_general_bounds(n, &[], &[]),
        OcpError::Stage { field: "lg", stage: 20, last: 19 },
        "lg"
    );

    // Invalid weights.
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_weight_diag(&with(&cfg.w_diag, 3, -1.0)),
        OcpError::Invalid { field: "W_diag", .. },
        "W_diag"
    );
    let mut asymmetric = [0.0; NY_E * NY_E];
    asymmetric[1] = 1.0;
    rejects!(
        solver,
        instance,
        good,
        |o: &mut Ocp| o.set_terminal_cost(NY_E, &[0.0; NY_E * NX], &asymmetric),
        OcpError::Invalid { field: "W_e", .. },
        "W_e"
    );
}

#[test]
fn feedback_rejects_a_bad_x0_and_then_works() {
    let instance = reference(CIRCLE);
    let mut reference_solver = solver_for(&instance, tight());
    reference_solver.solve().unwrap();
    reference_solver.prepare().unwrap();
    reference_solver.feedback(&instance.x0).unwrap();
    let expected = snapshot(&reference_solver);

    let mut solver = solver_for(&instance, tight());
    solver.solve().unwrap();
    let converged = snapshot(&solver);
    solver.prepare().unwrap();
    let mut bad = instance.x0.clone();
    bad[state::VY] = f64::NAN;
    match solver.feedback(&bad) {
        Err(SolverError::Ocp(OcpError::NonFinite { field: "x0", stage: None, index: state::VY, value }))
            if value.is_nan() => {}
        other => panic!("feedback(NaN) gave {other:?}"),
    }
    bad[state::VY] = INF;
    assert!(matches!(
        solver.feedback(&bad),
        Err(SolverError::Ocp(OcpError::NonFinite { field: "x0", index: state::VY, value: INF, .. }))
    ));
    match solver.feedback(&instance.x0[..NX - 1]) {
        Err(e @ SolverError::Ocp(OcpError::Dimension { field: "x0", expected: 13, got: 12, .. })) => {
            assert!(e.to_string().contains("`x0`"), "{e}");
        }
        other => panic!("feedback(short x0) gave {other:?}"),
    }
    // Nothing moved, and x̂ is still the good one.
    assert_eq!(solver.states(), &converged.x[..]);
    assert_eq!(solver.inputs(), &converged.u[..]);
    assert_eq!(solver.ocp().x0().as_slice(), instance.x0.as_slice());
    solver.feedback(&instance.x0).unwrap();
    assert_same_solution(&solver, &expected, 1e-12, "feedback after the rejected x0");
    // And a full SQP from the hover guess still gives the fresh answer.
    assert_recovers(&mut solver, &instance, &fresh_solution(&instance), "the rejected feedbacks");
}

#[test]
fn bad_guesses_and_settings_give_typed_errors() {
    let instance = reference(LINE);
    let good = fresh_solution(&instance);
    let mut solver = solver_for(&instance, tight());
    let (x, u) = hover(&instance);
    let n = instance.horizon();
    match solver.set_initial_guess(&vec![x; n], &vec![u; n]) {
        Err(SolverError::Dimension { what: "state guess", expected: 21, got: 20 }) => {}
        other => panic!("{other:?}"),
    }
    match solver.set_initial_guess(&vec![x; n + 1], &vec![u; n + 1]) {
        Err(SolverError::Dimension { what: "input guess", expected: 20, got: 21 }) => {}
        other => panic!("{other:?}"),
    }
    let mut xs = vec![x; n + 1];
    xs[3][state::PZ] = f64::NAN;
    match solver.set_initial_guess(&xs, &vec![u; n]) {
        Err(SolverError::Ocp(OcpError::NonFinite { field: "state guess", stage: Some(3), .. })) => {}
        other => panic!("{other:?}"),
    }
    let mut us = vec![u; n];
    us[7][input::TZ] = -INF;
    match solver.set_initial_guess(&vec![x; n + 1], &us) {
        Err(SolverError::Ocp(OcpError::NonFinite { field: "input guess", stage: Some(7), .. })) => {}
        other => panic!("{other:?}"),
    }
    let mut bad_u = u;
    bad_u[input::FZ] = f64::NAN;
    assert!(solver.set_constant_guess(&x, &bad_u).is_err());
    let cases = [
        ("tol_stat", SqpSettings { tol_stat: f64::NAN, ..SqpSettings::default() }),
        ("tol_eq", SqpSettings { tol_eq: 0.0, ..SqpSettings::default() }),
        ("tol_ineq", SqpSettings { tol_ineq: -1e-6, ..SqpSettings::default() }),
        ("tol_comp", SqpSettings { tol_comp: INF, ..SqpSettings::default() }),
        ("min_step", SqpSettings { min_step: 0.0, ..SqpSettings::default() }),
        ("min_step", SqpSettings { min_step: 2.0, ..SqpSettings::default() }),
        ("levenberg_marquardt", SqpSettings { levenberg_marquardt: -1.0, ..SqpSettings::default() }),
        ("levenberg_marquardt", SqpSettings { levenberg_marquardt: f64::NAN, ..SqpSettings::default() }),
    ];
    for (field, settings) in cases {
        match solver.set_settings(settings.clone()) {
            Err(SolverError::Settings(message)) => assert!(message.contains(field), "{message}"),
            other => panic!("{field}: {other:?}"),
        }
        let ocp = config(&instance).build().unwrap();
        match quadrotor::Solver::with_clarabel(ocp, settings) {
            Err(SolverError::Settings(message)) => assert!(message.contains(field), "{message}"),
            other => panic!("{field}: {other:?}"),
        }
    }
    assert_eq!(solver.settings(), &tight(), "rejected settings were kept");
    assert_recovers(&mut solver, &instance, &good, "bad guesses and settings");

    // Structural errors of a new OCP.
    let p = default_parameters();
    let invalid = |r: Result<quadrotor::Ocp, OcpError>| r.expect_err("accepted");
    assert!(matches!(invalid(quadrotor::Ocp::new(0, 0.05, &p, vec![], 0)), OcpError::Invalid { field: "horizon", .. }));
    assert!(matches!(invalid(quadrotor::Ocp::new(20, -0.05, &p, vec![], 0)), OcpError::Invalid { field: "step", .. }));
    assert!(matches!(
        invalid(quadrotor::Ocp::new(20, f64::NAN, &p, vec![], 0)),
        OcpError::Invalid { field: "step", .. }
    ));
    assert!(matches!(
        invalid(quadrotor::Ocp::new(20, 0.05, &p, vec![NX], 0)),
        OcpError::Invalid { field: "idxbx", .. }
    ));
    assert!(matches!(
        invalid(quadrotor::Ocp::new(20, 0.05, &p, vec![state::PZ, state::PZ], 0)),
        OcpError::Invalid { field: "idxbx", .. }
    ));
    assert!(matches!(
        invalid(quadrotor::Ocp::new(20, 0.05, &p[..NP - 1], vec![], 0)),
        OcpError::Dimension { field: "parameters", stage: None, expected: NP, got: NP_SHORT }
    ));
}

#[test]
fn bad_guess_names_the_offending_entry() {
    let instance = reference(LINE);
    let mut solver = solver_for(&instance, SqpSettings::default());
    let (x, u) = hover(&instance);
    let mut xs = vec![x; instance.horizon() + 1];
    xs[3][state::PZ] = INF;
    match solver.set_initial_guess(&xs, &vec![u; instance.horizon()]) {
        Err(SolverError::Ocp(OcpError::NonFinite { stage: Some(3), index: state::PZ, value: INF, .. })) => {}
        other => panic!("{other:?}"),
    }
}

// ---------------------------------------------------------------------------
// Infeasible QPs

fn assert_infeasible(result: Result<kestrel::sqp::SolveReport, SolverError>, what: &str) {
    match result {
        Err(e @ SolverError::Qp { iteration: 0, source: QpError::Infeasible }) => {
            assert!(e.to_string().contains("infeasible"), "{e}");
        }
        other => panic!("{what}: expected an infeasible QP, got {other:?}"),
    }
}

#[test]
fn contradicting_general_constraints_give_an_infeasible_qp() {
    let instance = reference(LINE);
    let star = fresh_solution(&instance);
    // Two rows on fz: fz >= 0.3 and fz <= 0.2 (each alone within the input box).
    let mut ocp = constrained_ocp(&instance, vec![], 2);
    let mut d = [0.0; 2 * NU];
    d[input::FZ * 2] = 1.0;
    d[input::FZ * 2 + 1] = 1.0;
    ocp.set_general_constraints(&[0.0; 2 * NX], &d).unwrap();
    ocp.set_general_bounds(0, &[0.3, -INF], &[INF, 0.2]).unwrap();
    let mut solver = constrained_solver(ocp, &instance, tight());
    let (x_guess, u_guess) = hover(&instance);
    assert_infeasible(solver.solve(), "solve");
    assert!(solver.states().iter().all(|x| *x == x_guess), "the iterate moved");
    assert!(solver.inputs().iter().all(|u| *u == u_guess), "the iterate moved");
    assert_infeasible(solver.prepare().and_then(|_| solver.feedback(&instance.x0)), "RTI");
    assert!(solver.states().iter().all(|x| *x == x_guess), "the iterate moved");
    assert_eq!(solver.qp_setups(), 1);

    // Feasible finite bounds with the same pattern: the engine updates in place.
    solver.ocp_mut().set_general_bounds(0, &[0.1, -INF], &[INF, 0.5]).unwrap();
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    assert_same_solution(&solver, &star, 1e-8, "inactive general constraints");
    assert_eq!(solver.qp_setups(), 1);

    // Without bounds (another pattern): one more setup, the same answer.
    solver.ocp_mut().set_general_bounds(0, &[-INF, -INF], &[INF, INF]).unwrap();
    cold_start(&mut solver, &instance);
    solver.solve().unwrap();
    assert_same_solution(&solver, &star, 1e-8, "no general constraints");
    assert_eq!(solver.qp_setups(), 2);
}

#[test]
fn an_unreachable_state_bound_gives_an_infeasible_qp() {
    let instance = reference(LINE);
    let star = fresh_solution(&instance);
    // pz >= 10 m one step (0.05 s) after starting at 0.1 m.
    let mut ocp = constrained_ocp(&instance, vec![state::PZ], 0);
    ocp.set_state_bounds(1, &[10.0], &[INF]).unwrap();
    let mut solver = constrained_solver(ocp, &instance, tight());
    assert_infeasible(solver.solve(), "solve");
    // Also from the converged solution of the unconstrained problem.
    solver.set_initial_guess(&star.x, &star.u).unwrap();
    assert_infeasible(solver.solve(), "warm solve");
    assert_eq!(solver.states(), &star.x[..]);
    // Restore a feasible (inactive) bound with the same pattern ...
    solver.ocp_mut().set_state_bounds(1, &[-10.0], &[INF]).unwrap();
    cold_start(&mut solver, &instance);
    assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
    assert_same_solution(&solver, &star, 1e-8, "inactive state bound");
    assert_eq!(solver.qp_setups(), 1);
    // ... and no bound at all.
    solver.ocp_mut().set_state_bounds(1, &[-INF], &[INF]).unwrap();
    cold_start(&mut solver, &instance);
    assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
    assert_same_solution(&solver, &star, 1e-8, "no state bound");
}

#[test]
fn active_state_and_general_constraints_hold_at_the_solution() {
    let instance = reference(LINE);
    let star = fresh_solution(&instance);
    let n = instance.horizon();
    // Cap the altitude 1 cm below the unconstrained optimum at the end, and
    // the thrust at 0.3 N (the optimum uses 0.24..0.33 N; hover is 0.265 N).
    let cap = star.x[n][state::PZ] - 0.01;
    let mut solutions = Vec::new();
    // Full steps and the line search (whose merit counts the state and
    // general rows too) reach the same constrained optimum.
    for line_search in [false, true] {
        let (solver, report) = capped_solution(&instance, cap, None, "clarabel", line_search).unwrap();
        assert_eq!(report.status, SqpStatus::Converged, "line search {line_search}: {report:?}");
        assert!(report.residuals.max() <= 1e-10);
        let top = solver.states().iter().map(|x| x[state::PZ]).fold(-INF, f64::max);
        let thrust = solver.inputs().iter().map(|u| u[input::FZ]).fold(-INF, f64::max);
        assert!((cap - 1e-6..=cap + 1e-9).contains(&top), "altitude cap {cap} not active: max pz {top}");
        assert!((0.3 - 1e-6..=0.3 + 1e-9).contains(&thrust), "thrust cap not active: max fz {thrust}");
        assert!(solver.cost() > star.cost, "constraints cannot lower the cost");
        solutions.push((solver.states().to_vec(), solver.inputs().to_vec()));
    }
    let (dx, du) = (max_diff(&solutions[0].0, &solutions[1].0), max_diff(&solutions[0].1, &solutions[1].1));
    assert!(dx <= 1e-8 && du <= 1e-8, "full steps and line search differ: {dx:e}, {du:e}");
}

#[test]
fn general_constraint_matrices_set_after_construction_take_effect() {
    let instance = reference(LINE);
    let mut d = [0.0; NU];
    d[input::FZ] = 1.0;
    let with_rows = |ocp: &mut quadrotor::Ocp| {
        ocp.set_general_constraints(&[0.0; NX], &d).unwrap();
        for k in 0..instance.horizon() {
            ocp.set_general_bounds(k, &[-INF], &[0.3]).unwrap();
        }
    };
    let mut before = constrained_ocp(&instance, vec![], 1);
    with_rows(&mut before);
    let mut a = constrained_solver(before, &instance, tight());
    assert_eq!(a.solve().unwrap().status, SqpStatus::Converged);
    let mut b = constrained_solver(constrained_ocp(&instance, vec![], 1), &instance, tight());
    with_rows(b.ocp_mut());
    let report = b.solve().unwrap_or_else(|e| panic!("constraint rows set through ocp_mut(): {e}"));
    assert_eq!(report.status, SqpStatus::Converged);
    assert_same_solution(&b, &snapshot(&a), 1e-9, "rows set before vs after Solver::new");
}

#[test]
fn infinite_and_inactive_extra_constraints_do_not_change_the_solution() {
    for name in [LINE, SATURATED] {
        let instance = reference(name);
        let star = fresh_solution(&instance);
        let mut ocp = constrained_ocp(&instance, vec![state::PX, state::PZ, state::VZ], 2);
        // Arbitrary rows; no bounds on them yet.
        let c: Vec<f64> = (0..2 * NX).map(|i| ((i * 7) as f64).sin()).collect();
        let d: Vec<f64> = (0..2 * NU).map(|i| ((i * 3) as f64).cos()).collect();
        ocp.set_general_constraints(&c, &d).unwrap();
        let mut solver = constrained_solver(ocp, &instance, tight());
        assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
        assert_same_solution(&solver, &star, 1e-9, name);
        // Far-away finite bounds.
        for k in 1..=instance.horizon() {
            solver.ocp_mut().set_state_bounds(k, &[-100.0, -100.0, -100.0], &[100.0, 100.0, 100.0]).unwrap();
        }
        for k in 0..instance.horizon() {
            solver.ocp_mut().set_general_bounds(k, &[-1e3, -1e3], &[1e3, 1e3]).unwrap();
        }
        cold_start(&mut solver, &instance);
        assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
        assert_same_solution(&solver, &star, 1e-8, name);
    }
}

// ---------------------------------------------------------------------------
// Clarabel setups

fn perturbed(v: &[f64], seed: usize, amplitude: f64, count: usize) -> Vec<f64> {
    v.iter()
        .enumerate()
        .map(|(j, &x)| if j < count { x + amplitude * ((seed * 13 + j * 7 + 1) as f64).sin() } else { x })
        .collect()
}

/// Loads reference `instance` with its references shifted by `shift` stages
/// and x̂ perturbed in position and velocity.
fn load_variant(solver: &mut quadrotor::Solver, instance: &Instance, shift: usize, seed: usize) {
    let n = instance.horizon();
    let ocp = solver.ocp_mut();
    for k in 0..n {
        ocp.set_yref(k, &instance.yref[(k + shift).min(n - 1)]).unwrap();
    }
    ocp.set_yref_e(&instance.yref_e).unwrap();
    ocp.set_x0(&perturbed(&instance.x0, seed, 0.01, 6)).unwrap();
}

fn rti_steps(solver: &mut quadrotor::Solver, steps: usize, seed: usize) {
    for i in 0..steps {
        solver.shift(0.01).unwrap();
        solver.prepare().unwrap();
        let x0 = perturbed(solver.states()[0].as_slice(), seed + i, 1e-4, 6);
        assert_eq!(solver.feedback(&x0).unwrap().status, SqpStatus::RtiStep);
    }
}

#[test]
fn clarabel_is_set_up_once_for_many_instances() {
    let instances: Vec<Instance> = REFERENCES.iter().map(|name| reference(name)).collect();
    let mut solver = solver_for(&instances[0], SqpSettings::default());
    let mut costs = Vec::new();
    let mut qps = 0;
    for i in 0..20 {
        let instance = &instances[i % instances.len()];
        load_variant(&mut solver, instance, i / instances.len(), i);
        if i % 2 == 0 {
            cold_start(&mut solver, instance);
        }
        let report = solver.solve().unwrap();
        assert_eq!(report.status, SqpStatus::Converged, "variant {i}: {report:?}");
        assert!(report.residuals.max() <= 1e-6);
        qps += report.sqp_iterations;
        costs.push(solver.cost());
        if i % 5 == 4 {
            rti_steps(&mut solver, 5, i);
            qps += 5;
        }
    }
    assert!(qps > 40, "only {qps} QPs were solved");
    costs.sort_by(f64::total_cmp);
    assert!(costs.windows(2).all(|w| w[0] != w[1]), "the 20 variants should differ: {costs:?}");
    assert_eq!(solver.qp_setups(), 1, "Clarabel was rebuilt during {qps} QPs");
}

#[test]
fn changing_which_bounds_are_finite_triggers_exactly_one_setup() {
    let instance = reference(CIRCLE);
    let other = reference(LEMNISCATE);
    let cfg = config(&instance);
    let mut solver = solver_for(&instance, SqpSettings::default());
    solver.solve().unwrap();
    rti_steps(&mut solver, 3, 0);
    assert_eq!(solver.qp_setups(), 1);

    // New finite values, same pattern: no setup.
    let mut ubu = cfg.ubu;
    ubu[input::FZ] = 0.55;
    solver.ocp_mut().set_input_bounds(3, &cfg.lbu, &ubu).unwrap();
    cold_start(&mut solver, &instance);
    solver.solve().unwrap();
    assert_eq!(solver.qp_setups(), 1);

    // One bound made infinite: exactly one more setup, however many QPs follow.
    let mut lbu = cfg.lbu;
    lbu[input::TZ] = -INF;
    solver.ocp_mut().set_input_bounds(7, &lbu, &cfg.ubu).unwrap();
    cold_start(&mut solver, &instance);
    let report = solver.solve().unwrap();
    assert!(report.sqp_iterations > 1);
    assert_eq!(solver.qp_setups(), 2);
    load_variant(&mut solver, &other, 0, 1);
    solver.solve().unwrap();
    rti_steps(&mut solver, 3, 1);
    assert_eq!(solver.qp_setups(), 2);

    // Back to the original pattern: one more.
    solver.ocp_mut().set_all_input_bounds(&cfg.lbu, &cfg.ubu).unwrap();
    load_variant(&mut solver, &instance, 0, 2);
    solver.solve().unwrap();
    rti_steps(&mut solver, 3, 2);
    assert_eq!(solver.qp_setups(), 3);
}

#[test]
fn rebuild_every_solve_gives_the_same_answer_with_one_setup_per_qp() {
    let instance = reference(LEMNISCATE);
    let star = fresh_solution(&instance);
    let mut ocp = config(&instance).build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let engine = ClarabelQp::new(ClarabelSettings { rebuild_every_solve: true, ..ClarabelSettings::default() });
    let mut solver = quadrotor::Solver::new(ocp, tight(), Box::new(engine)).unwrap();
    assert_eq!(solver.engine_name(), "clarabel");
    cold_start(&mut solver, &instance);
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged);
    assert_same_solution(&solver, &star, 1e-9, "rebuild_every_solve");
    assert_eq!(solver.qp_setups(), report.sqp_iterations);
    rti_steps(&mut solver, 2, 0);
    assert_eq!(solver.qp_setups(), report.sqp_iterations + 2);
}

// ---------------------------------------------------------------------------
// KKT at convergence

/// First-order optimality of `(xs, us)` checked without the solver's
/// multipliers: eliminate the states with the adjoint recursion of the RK4
/// sensitivities and check the sign conditions of the reduced gradient in
/// `u` against the box. Returns the dynamics defect, the worst violation of
/// the sign conditions and the active bounds `(k, i, "lower"|"upper")`.
/// The altitude cap and thrust cap of the test above, hard or soft with
/// `penalty`, solved by `engine` ("clarabel" or "riccati").
fn capped_solution(
    instance: &Instance,
    cap: f64,
    penalty: Option<SoftPenalty>,
    engine: &str,
    line_search: bool,
) -> Result<(quadrotor::Solver, kestrel::sqp::SolveReport), SolverError> {
    let n = instance.horizon();
    let mut ocp = constrained_ocp(instance, vec![state::PZ], 1);
    if penalty.is_some() {
        let soft = SoftRows { state: vec![0], general: vec![0], ..SoftRows::default() };
        ocp = ocp.with_soft_rows(soft).unwrap();
    }
    let mut d = [0.0; NU];
    d[input::FZ] = 1.0;
    ocp.set_general_constraints(&[0.0; NX], &d).unwrap();
    for k in 1..=n {
        ocp.set_state_bounds(k, &[-INF], &[cap]).unwrap();
    }
    for k in 0..n {
        ocp.set_general_bounds(k, &[-INF], &[0.3]).unwrap();
    }
    if let Some(p) = penalty {
        ocp.set_all_soft_penalties(SoftRow::State(0), p).unwrap();
        ocp.set_all_soft_penalties(SoftRow::General(0), p).unwrap();
    }
    let settings = SqpSettings { line_search, ..tight() };
    let mut solver = match engine {
        "riccati" => quadrotor::Solver::with_riccati(ocp, settings)?,
        _ => quadrotor::Solver::with_clarabel(ocp, settings)?,
    };
    cold_start(&mut solver, instance);
    let report = solver.solve()?;
    Ok((solver, report))
}

#[test]
fn soft_rows_are_exact_with_a_large_l1_penalty_and_priced_with_a_small_one() {
    let instance = reference(LINE);
    let star = fresh_solution(&instance);
    let n = instance.horizon();
    let cap = star.x[n][state::PZ] - 0.01;
    let (hard, _) = capped_solution(&instance, cap, None, "clarabel", false).unwrap();
    for engine in ["clarabel", "riccati"] {
        for line_search in [false, true] {
            let what = format!("{engine}, line search {line_search}");
            // An exact penalty: the hard solution, slack 0.
            let exact = SoftPenalty::both_sides(1e4, 0.0);
            let (solver, report) = capped_solution(&instance, cap, Some(exact), engine, line_search).unwrap();
            assert_eq!(report.status, SqpStatus::Converged, "{what}: {report:?}");
            let dx = max_diff(solver.states(), hard.states());
            let du = max_diff(solver.inputs(), hard.inputs());
            assert!(dx <= 1e-6 && du <= 1e-6, "{what}: exact penalty off the hard solution by {dx:e}, {du:e}");
            assert!((solver.cost() - hard.cost()).abs() <= 1e-8 * hard.cost(), "{what}: cost");
            // A soft price: the caps give way, the cost lies between the
            // free and the hard optimum, and it includes the price.
            let priced = SoftPenalty::both_sides(0.0, 50.0);
            let (solver, report) = capped_solution(&instance, cap, Some(priced), engine, line_search).unwrap();
            assert_eq!(report.status, SqpStatus::Converged, "{what}: {report:?}");
            assert!(report.residuals.max() <= 1e-10, "{what}: {:?}", report.residuals);
            let top = solver.states().iter().map(|x| x[state::PZ]).fold(-INF, f64::max);
            assert!(top > cap + 1e-5, "{what}: the soft altitude cap should give way (max pz {top}, cap {cap})");
            assert!(star.cost < solver.cost() && solver.cost() < hard.cost(), "{what}: cost {}", solver.cost());
            let (ocp, xs, us) = (solver.ocp(), solver.states(), solver.inputs());
            let price: f64 = (0..=n).map(|k| ocp.soft_cost(k, &xs[k], us.get(k)).0).sum();
            assert!(price > 0.0, "{what}: the violation must be priced");
        }
    }
    // Both engines reach the same priced optimum.
    let priced = Some(SoftPenalty::both_sides(0.0, 50.0));
    let (a, _) = capped_solution(&instance, cap, priced, "clarabel", false).unwrap();
    let (b, _) = capped_solution(&instance, cap, priced, "riccati", false).unwrap();
    let (dx, du) = (max_diff(a.states(), b.states()), max_diff(a.inputs(), b.inputs()));
    assert!(dx <= 1e-6 && du <= 1e-6, "engines differ on the soft OCP: {dx:e}, {du:e}");
}

#[test]
fn a_soft_row_makes_an_unreachable_bound_a_price_instead_of_an_infeasible_qp() {
    let instance = reference(LINE);
    // 10 m below the start at every stage: no input reaches it.
    let cap = instance.x0[state::PZ] - 10.0;
    for engine in ["clarabel", "riccati"] {
        match capped_solution(&instance, cap, None, engine, false) {
            Err(SolverError::Qp { source: QpError::Infeasible, .. }) => {}
            other => panic!("{engine}: the hard cap must be infeasible, got {:?}", other.map(|(_, r)| r)),
        }
        let penalty = SoftPenalty::both_sides(10.0, 100.0);
        let (solver, report) = capped_solution(&instance, cap, Some(penalty), engine, true).unwrap();
        assert_eq!(report.status, SqpStatus::Converged, "{engine}: {report:?}");
        assert!(solver.states().iter().all(|x| x.iter().all(|v| v.is_finite())));
    }
}

fn independent_kkt(solver: &quadrotor::Solver) -> (f64, f64, Vec<(usize, usize, &'static str)>) {
    let (ocp, xs, us) = (solver.ocp(), solver.states(), solver.inputs());
    let (n, h) = (ocp.horizon(), ocp.step(0));
    let mut kernels = quadrotor::Kernels::new().unwrap();
    let mut defect = (xs[0] - ocp.x0()).amax();
    let mut sens = Vec::with_capacity(n);
    for k in 0..n {
        let s = kernels.rk4_sensitivities(&xs[k], &us[k], ocp.parameters(k), h).unwrap();
        defect = defect.max((s.x_next - xs[k + 1]).amax());
        sens.push(s);
    }
    let mut lambda = ocp.terminal_gradient(&xs[n]);
    let mut violation = 0.0f64;
    let mut active = Vec::new();
    for k in (0..n).rev() {
        let (gx, gu) = ocp.stage_gradient(k, &xs[k], &us[k]);
        let g = gu + sens[k].b.transpose() * lambda;
        lambda = gx + sens[k].a.transpose() * lambda;
        let (lb, ub) = ocp.input_bounds(k);
        for i in 0..NU {
            let range = ub[i] - lb[i];
            let at_lower = us[k][i] - lb[i] <= 1e-6 * range;
            let at_upper = ub[i] - us[k][i] <= 1e-6 * range;
            violation = violation.max(lb[i] - us[k][i]).max(us[k][i] - ub[i]);
            // At a lower bound the gradient may push down (g >= 0), at an
            // upper bound up (g <= 0); elsewhere it must vanish.
            violation = violation.max(match (at_lower, at_upper) {
                (true, false) => -g[i],
                (false, true) => g[i],
                (false, false) => g[i].abs(),
                (true, true) => 0.0,
            });
            if at_lower {
                active.push((k, i, "lower"));
            }
            if at_upper {
                active.push((k, i, "upper"));
            }
        }
    }
    active.sort_unstable();
    (defect, violation, active)
}

#[test]
fn residuals_are_within_tolerance_at_convergence_and_kkt_holds() {
    for name in REFERENCES {
        let instance = reference(name);
        for tol in [1e-6, 1e-8, 1e-10] {
            let mut solver =
                solver_for(&instance, SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(tol));
            let report = solver.solve().unwrap();
            assert_eq!(report.status, SqpStatus::Converged, "{name} tol {tol}: {report:?}");
            assert_eq!(report.residuals, solver.residuals());
            let r = solver.residuals();
            assert!(r.max() <= tol, "{name} tol {tol}: {r:?}");
            assert!(r.stat <= tol && r.eq <= tol && r.ineq <= tol && r.comp <= tol, "{name}: {r:?}");
        }
        // Separate tolerances are honoured separately.
        let settings = SqpSettings {
            tol_stat: 1e-9,
            tol_eq: 1e-11,
            tol_ineq: 1e-11,
            tol_comp: 1e-10,
            max_iter: 200,
            ..SqpSettings::default()
        };
        let mut solver = solver_for(&instance, settings);
        let r = solver.solve().unwrap().residuals;
        assert!(r.stat <= 1e-9 && r.eq <= 1e-11 && r.ineq <= 1e-11 && r.comp <= 1e-10, "{name}: {r:?}");

        // Independent check at 1e-10.
        let mut solver = solver_for(&instance, tight());
        solver.solve().unwrap();
        let (defect, violation, active) = independent_kkt(&solver);
        assert!(defect <= 1e-10, "{name}: dynamics defect {defect:e}");
        assert!(violation <= 1e-8, "{name}: reduced-gradient sign conditions violated by {violation:e}");
        // The active input bounds are the ones acados reports.
        let text = std::fs::read_to_string(reference_path(name)).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut expected: Vec<(usize, usize, &str)> = json["active_input_bounds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| (a[0].as_u64().unwrap() as usize, a[1].as_u64().unwrap() as usize, a[2].as_str().unwrap()))
            .collect();
        expected.sort_unstable();
        assert_eq!(active, expected, "{name}: active input bounds");
        println!("{name}: defect {defect:.1e}, KKT sign violation {violation:.1e}, {} active bounds", active.len());
    }
}

/// The speculative QP in `prepare()` (Riccati hot start) changes where the
/// feedback QP starts, not its answer: a perturbed-x0 RTI sequence gives the
/// same iterates with and without it. With measurements near the prediction
/// the feedback is one step on the speculative factorisation.
#[test]
fn speculative_prepare_changes_speed_not_answers() {
    for name in [CIRCLE, SATURATED] {
        let instance = reference(name);
        // Per feedback, the factorisations it needed.
        let run = |speculative: bool, measurement_error: f64| {
            let mut ocp = config(&instance).build().unwrap();
            instance.apply(&mut ocp).unwrap();
            let settings = SqpSettings { speculative_prepare: speculative, ..SqpSettings::default() };
            let mut solver = quadrotor::Solver::with_riccati(ocp, settings).unwrap();
            cold_start(&mut solver, &instance);
            let mut plant = quadrotor::Kernels::new().unwrap();
            let (mut factorizations, mut x0) = (Vec::new(), SVector::<f64, NX>::from_column_slice(&instance.x0));
            for step in 0..15 {
                solver.prepare().unwrap();
                factorizations.push(solver.feedback(x0.as_slice()).unwrap().qp_factorizations);
                // The model as the plant over 10 ms, measured with an error.
                x0 = plant.rk4(&x0, solver.u0(), &SVector::from(default_parameters()), 0.01).unwrap();
                x0[state::VX] += measurement_error * (step as f64).sin();
                solver.shift_with_prediction(0.01).unwrap();
            }
            (solver.states().to_vec(), solver.inputs().to_vec(), factorizations)
        };
        for measurement_error in [1e-2, 1e-4] {
            let (xs_a, us_a, hot) = run(true, measurement_error);
            let (xs_b, us_b, plain) = run(false, measurement_error);
            println!(
                "{name}, measurement error {measurement_error} m/s: feedback factorisations {hot:?} with speculative prepare, {plain:?} without"
            );
            let (dx, du) = (max_diff(&xs_a, &xs_b), max_diff(&us_a, &us_b));
            println!("max difference: states {dx:e}, inputs {du:e}");
            // Both solve every QP to tolerance; over 15 steps the flat
            // quaternion directions accumulate ~1e-7.
            assert!(dx <= 1e-6 && du <= 1e-7, "{name}: {dx:e} {du:e}");
            assert!(hot.iter().sum::<usize>() < plain.iter().sum(), "the hot start must save feedback factorisations");
            assert!(plain[1..].iter().all(|&f| f >= 1), "without it every feedback factorises");
            if name == CIRCLE {
                // The first measurement is far from the cold guess; after that
                // the roll-out finishes every feedback.
                assert!(hot[1..].iter().all(|&f| f == 0), "{name}: {hot:?}");
            }
        }
    }
}

/// The benchmark OCP with the model's tilt row `1 − 2(qx² + qy²) >= cos_max`
/// on stages 1..N, hard or soft with `penalty`.
fn tilted(instance: &Instance, cos_max: f64, penalty: Option<SoftPenalty>) -> quadrotor::Ocp {
    use kestrel::Model;
    let rows = <quadrotor::Quadrotor as Model<NX, NU, NP>>::CONSTRAINTS;
    let mut ocp = config(instance).build().unwrap().with_constraints(rows).unwrap();
    if let Some(p) = penalty {
        let soft = SoftRows { general: vec![0], general_e: vec![0], ..SoftRows::default() };
        ocp = ocp.with_soft_rows(soft).unwrap();
        ocp.set_all_soft_penalties(SoftRow::General(0), p).unwrap();
    }
    let tilt = ocp.constraint_index("tilt").unwrap();
    for k in 1..=instance.horizon() {
        ocp.set_constraint_bounds(k, tilt, cos_max, INF).unwrap();
    }
    instance.apply(&mut ocp).unwrap();
    ocp
}

fn solve_with(
    ocp: quadrotor::Ocp,
    instance: &Instance,
    engine: &str,
) -> (quadrotor::Solver, kestrel::sqp::SolveReport) {
    let mut solver = match engine {
        "riccati" => quadrotor::Solver::with_riccati(ocp, tight()).unwrap(),
        _ => quadrotor::Solver::with_clarabel(ocp, tight()).unwrap(),
    };
    cold_start(&mut solver, instance);
    let report = solver.solve().unwrap();
    (solver, report)
}

/// The smallest `1 − 2(qx² + qy²)` over stages 1..N: the cosine of the
/// largest tilt.
fn min_tilt_cosine(solver: &quadrotor::Solver) -> f64 {
    solver.states()[1..].iter().map(|x| 1.0 - 2.0 * (x[state::QX].powi(2) + x[state::QY].powi(2))).fold(INF, f64::min)
}

/// The cosine of 90 % of the largest tilt of the free optimum of `instance`.
/// (At half the angle, full-step Gauss-Newton SQP no longer converges: the
/// curvature of the tilt row that it leaves out then matters.)
fn tilt_limit_below_free(instance: &Instance) -> f64 {
    let mut ocp = config(instance).build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let (free, _) = solve_with(ocp, instance, "riccati");
    (0.9 * min_tilt_cosine(&free).acos()).cos()
}

#[test]
fn a_nonlinear_tilt_limit_holds_hard_is_exact_soft_and_priced_soft() {
    let instance = reference(CIRCLE);
    let free = fresh_solution(&instance);
    let cos_max = tilt_limit_below_free(&instance);
    let mut hard = Vec::new();
    for engine in ["clarabel", "riccati"] {
        let (solver, report) = solve_with(tilted(&instance, cos_max, None), &instance, engine);
        assert_eq!(report.status, SqpStatus::Converged, "{engine}: {report:?}");
        assert!(report.residuals.max() <= 1e-10, "{engine}: {:?}", report.residuals);
        let worst = min_tilt_cosine(&solver);
        assert!(worst >= cos_max - 1e-9, "{engine}: the tilt limit is violated ({worst} < {cos_max})");
        assert!(worst <= cos_max + 1e-6, "{engine}: the tilt limit should be active");
        assert!(solver.cost() > free.cost, "{engine}: a limit cannot lower the cost");
        hard.push(solver);
    }
    let (dx, du) = (max_diff(hard[0].states(), hard[1].states()), max_diff(hard[0].inputs(), hard[1].inputs()));
    assert!(dx <= 1e-6 && du <= 1e-6, "engines differ on the tilt-limited OCP: {dx:e}, {du:e}");
    for engine in ["clarabel", "riccati"] {
        // An exact L1 penalty reproduces the hard optimum.
        let (solver, report) =
            solve_with(tilted(&instance, cos_max, Some(SoftPenalty::both_sides(1e3, 0.0))), &instance, engine);
        assert_eq!(report.status, SqpStatus::Converged, "{engine} exact: {report:?}");
        let (dx, du) = (max_diff(solver.states(), hard[1].states()), max_diff(solver.inputs(), hard[1].inputs()));
        assert!(dx <= 1e-6 && du <= 1e-6, "{engine}: the exact soft tilt is off the hard one by {dx:e}, {du:e}");
        assert!((solver.cost() - hard[1].cost()).abs() <= 1e-8 * hard[1].cost(), "{engine}: exact soft cost");
        // A small L2 price lets the tilt exceed the limit, at a price.
        let (solver, report) =
            solve_with(tilted(&instance, cos_max, Some(SoftPenalty::both_sides(0.0, 10.0))), &instance, engine);
        assert_eq!(report.status, SqpStatus::Converged, "{engine} priced: {report:?}");
        assert!(
            min_tilt_cosine(&solver) < cos_max - 1e-9,
            "{engine}: a small price should let the tilt exceed the limit"
        );
        assert!(free.cost < solver.cost() && solver.cost() < hard[1].cost(), "{engine}: priced cost {}", solver.cost());
    }
}

#[test]
fn rti_with_a_tilt_limit_prepares_shifts_and_feeds_back() {
    let instance = reference(CIRCLE);
    let cos_max = tilt_limit_below_free(&instance);
    let ocp = tilted(&instance, cos_max, Some(SoftPenalty::both_sides(100.0, 1000.0)));
    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default()).unwrap();
    cold_start(&mut solver, &instance);
    solver.solve().unwrap();
    let h = solver.ocp().step(0);
    for _ in 0..20 {
        solver.shift_with_prediction(h).unwrap();
        solver.prepare().unwrap();
        let x0: Vec<f64> = solver.states()[0].iter().copied().collect();
        let report = solver.feedback(&x0).unwrap();
        assert_eq!(report.status, SqpStatus::RtiStep);
        assert!(solver.inputs().iter().all(|u| u.iter().all(|v| v.is_finite())));
    }
    let worst = min_tilt_cosine(&solver);
    assert!(worst > cos_max - 0.01, "RTI should keep the soft tilt limit nearly: {worst} against {cos_max}");
}

#[test]
fn path_constraint_setters_name_the_row_in_their_errors() {
    let instance = reference(CIRCLE);
    let mut ocp = tilted(&instance, 0.9, None);
    match ocp.constraint_index("tilt_x") {
        Err(OcpError::Invalid { reason, .. }) => {
            assert!(reason.contains("tilt_x") && reason.contains("tilt"), "{reason}")
        }
        other => panic!("an unknown row name must be an error, got {other:?}"),
    }
    assert!(matches!(ocp.set_constraint_bounds(3, 0, 1.0, 0.5), Err(OcpError::Bounds { field: "tilt", .. })));
    assert!(matches!(ocp.set_constraint_bounds(3, 0, f64::NAN, 1.0), Err(OcpError::NonFinite { field: "tilt", .. })));
    assert!(matches!(ocp.set_constraint_bounds(3, 1, 0.0, 1.0), Err(OcpError::Invalid { .. })));
    assert!(matches!(ocp.set_constraint_bounds(999, 0, 0.0, 1.0), Err(OcpError::Stage { .. })));
    // Soft rows declared first, then the constraints: refused, with the reason.
    let soft_first =
        config(&instance).build().unwrap().with_soft_rows(SoftRows { input: vec![0], ..SoftRows::default() });
    use kestrel::Model;
    let rows = <quadrotor::Quadrotor as Model<NX, NU, NP>>::CONSTRAINTS;
    assert!(matches!(soft_first.unwrap().with_constraints(rows), Err(OcpError::Invalid { field: "constraints", .. })));
    // The OCP still solves after the rejected calls.
    let mut solver = quadrotor::Solver::with_riccati(ocp, tight()).unwrap();
    cold_start(&mut solver, &instance);
    assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
}

/// Per-stage weights: setting every stage's weight one by one is the same
/// OCP as the common weight (bit for bit); a heavier weight on the second
/// half of the horizon moves the solution, both engines agree on it, and the
/// cost is that of the stage weights.
#[test]
fn per_stage_weights_are_the_common_weight_when_equal_and_change_the_solution_when_not() {
    let instance = reference("circle_t4.00_offset.json");
    let cfg = config(&instance);
    let mut ocp = constrained_ocp(&instance, vec![], 0);
    let mut reference_solver = quadrotor::Solver::with_riccati(ocp.clone(), tight()).unwrap();
    cold_start(&mut reference_solver, &instance);
    assert_eq!(reference_solver.solve().unwrap().status, SqpStatus::Converged);
    let common = snapshot(&reference_solver);
    let n = cfg.horizon;
    for k in 0..n {
        ocp.set_stage_weight_diag(k, &cfg.w_diag).unwrap();
    }
    let mut solver = quadrotor::Solver::with_riccati(ocp.clone(), tight()).unwrap();
    cold_start(&mut solver, &instance);
    assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
    assert_same_solution(&solver, &common, 0.0, "stage-by-stage equal weights");

    let heavy: Vec<f64> = cfg.w_diag.iter().map(|w| 10.0 * w).collect();
    for k in n / 2..n {
        ocp.set_stage_weight_diag(k, &heavy).unwrap();
    }
    assert!(matches!(ocp.set_stage_weight_diag(n, &heavy), Err(OcpError::Stage { .. })));
    assert!(matches!(ocp.set_stage_weight_diag(0, &heavy[1..]), Err(OcpError::Dimension { stage: Some(0), .. })));
    let mut riccati = quadrotor::Solver::with_riccati(ocp.clone(), tight()).unwrap();
    let mut clarabel = quadrotor::Solver::with_clarabel(ocp.clone(), tight()).unwrap();
    for solver in [&mut riccati, &mut clarabel] {
        cold_start(solver, &instance);
        assert_eq!(solver.solve().unwrap().status, SqpStatus::Converged);
    }
    assert!(max_diff(riccati.states(), clarabel.states()) <= 1e-7, "engines differ");
    assert!(max_diff(riccati.states(), &common.x) > 1e-4, "the heavier weights must move the solution");
    // The cost by hand: h ½ rᵀ W_k r with each stage's own weight.
    let (xs, us) = (riccati.states(), riccati.inputs());
    let mut cost = 0.0;
    for k in 0..n {
        let w: &[f64] = if k < n / 2 { &cfg.w_diag } else { &heavy };
        let y: Vec<f64> = xs[k].iter().chain(us[k].iter()).copied().collect();
        cost += 0.5
            * cfg.step
            * y.iter().zip(ocp.yref(k).iter()).zip(w).map(|((y, r), w)| w * (y - r) * (y - r)).sum::<f64>();
    }
    let terminal: f64 = TERMINAL_STATES
        .iter()
        .zip(ocp.yref_e().iter())
        .zip(&cfg.w_e_diag)
        .map(|((&s, r), w)| w * (xs[n][s] - r) * (xs[n][s] - r))
        .sum();
    cost += 0.5 * terminal;
    assert!((riccati.cost() - cost).abs() <= 1e-10 * cost, "{} vs {cost}", riccati.cost());
}
