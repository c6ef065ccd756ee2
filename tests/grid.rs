//! Non-uniform shooting grids (`Ocp::with_steps`, the spec's
//! `ocp.stage_steps`): bad grids are refused with the field named; a grid
//! of equal steps solves exactly as the uniform OCP; on a non-uniform grid
//! the converged solution satisfies each interval's own RK4 step and the
//! cost is the sum of `h_k`-weighted stage terms, recomputed here by hand;
//! the shift interpolates on that grid.

use kestrel::nalgebra::SVector;
use kestrel::ocp::OcpError;
use kestrel::sqp::{SqpSettings, SqpStatus};
use kestrel_app::benchmark::QuadrotorOcpConfig;
use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::spec::BenchmarkSpec;

/// Two 10 ms intervals, then 50 ms ones: a 1 s horizon in 22 stages.
fn fine_then_coarse() -> Vec<f64> {
    let mut steps = vec![0.01, 0.01];
    steps.extend([0.05; 19]);
    steps.push(0.03);
    steps
}

/// The benchmark OCP on `steps`, hover at 1 m as the reference, starting
/// 0.2 m beside it with a tilt, so the plan has something to do.
fn hover_problem(steps: Option<Vec<f64>>) -> (quadrotor::Solver, QuadrotorOcpConfig) {
    let spec = BenchmarkSpec::builtin();
    let mut config = QuadrotorOcpConfig::from_spec(&spec);
    if let Some(steps) = &steps {
        config.horizon = steps.len();
    }
    config.steps = steps;
    let mut ocp = config.build().unwrap();
    let hover = config.hover_input();
    let mut yref = [0.0; 17];
    yref[2] = 1.0;
    yref[6] = 1.0;
    yref[13..].copy_from_slice(&hover);
    for k in 0..config.horizon {
        ocp.set_yref(k, &yref).unwrap();
    }
    ocp.set_yref_e(&[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0[state::PX] = 0.2;
    x0[state::PZ] = 1.0;
    let half = 0.1_f64;
    x0[state::QW] = half.cos();
    x0[state::QX] = half.sin();
    ocp.set_x0(x0.as_slice()).unwrap();
    let mut solver =
        quadrotor::Solver::with_riccati(ocp, SqpSettings { tol_stat: 1e-10, tol_eq: 1e-10, ..SqpSettings::default() })
            .unwrap();
    solver.set_constant_guess(&x0, &SVector::from(hover)).unwrap();
    (solver, config)
}

#[test]
fn bad_grids_are_refused_and_the_ocp_keeps_its_own() {
    let spec = BenchmarkSpec::builtin();
    let mut ocp = QuadrotorOcpConfig::from_spec(&spec).build().unwrap();
    let n = ocp.horizon();
    for (steps, says) in [
        (vec![0.05; n - 1], "19 interval lengths for a horizon of 20"),
        ([vec![0.05; n - 1], vec![0.0]].concat(), "interval 19 must be positive and finite, got 0"),
        ([vec![f64::NAN], vec![0.05; n - 1]].concat(), "interval 0 must be positive and finite, got NaN"),
        ([vec![0.01], vec![f64::INFINITY; n - 1]].concat(), "interval 1 must be positive and finite, got inf"),
    ] {
        let error = ocp.set_steps(&steps).unwrap_err();
        assert!(matches!(error, OcpError::Invalid { field: "steps", .. }), "{error:?}");
        assert!(error.to_string().contains(says), "{error}");
        assert!(ocp.is_uniform() && ocp.steps() == [0.05; 20].as_slice(), "the OCP changed: {:?}", ocp.steps());
    }

    // The spec key: one length per stage.
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/benchmark/quadrotor.toml")).unwrap();
    let short = text.replacen("horizon_steps = 20", "horizon_steps = 20\nstage_steps = [0.01, 0.05]", 1);
    let error = BenchmarkSpec::from_toml_str(&short, "short.toml").unwrap_err().to_string();
    assert!(error.contains("ocp.stage_steps") && error.contains("has 2 intervals, ocp.horizon_steps is 20"), "{error}");
    let negative = text.replacen("horizon_steps = 20", "horizon_steps = 2\nstage_steps = [0.01, -0.05]", 1);
    let error = BenchmarkSpec::from_toml_str(&negative, "negative.toml").unwrap_err().to_string();
    assert!(error.contains("ocp.stage_steps[1]"), "{error}");
    let good = text.replacen("horizon_steps = 20", "horizon_steps = 2\nstage_steps = [0.01, 0.05]", 1);
    let spec = BenchmarkSpec::from_toml_str(&good, "good.toml").unwrap();
    assert!((spec.ocp.horizon_time() - 0.06).abs() < 1e-15);
    let ocp = QuadrotorOcpConfig::from_spec(&spec).build().unwrap();
    assert_eq!(ocp.steps(), [0.01, 0.05].as_slice());
}

#[test]
fn a_grid_of_equal_steps_solves_as_the_uniform_ocp() {
    let (mut uniform, _) = hover_problem(None);
    let (mut equal, _) = hover_problem(Some(vec![0.05; 20]));
    let (a, b) = (uniform.solve().unwrap(), equal.solve().unwrap());
    assert_eq!(a.status, SqpStatus::Converged);
    assert_eq!((a.sqp_iterations, a.qp_iterations), (b.sqp_iterations, b.qp_iterations));
    assert!(uniform.states() == equal.states() && uniform.inputs() == equal.inputs());
    assert!(uniform.cost() == equal.cost());
}

#[test]
fn each_interval_integrates_its_own_step_and_weighs_its_cost() {
    let steps = fine_then_coarse();
    let (mut solver, config) = hover_problem(Some(steps.clone()));
    let report = solver.solve().unwrap();
    assert_eq!(report.status, SqpStatus::Converged, "{report:?}");
    let (xs, us) = (solver.states(), solver.inputs());
    let mut kernels = quadrotor::Kernels::new().unwrap();
    let p = SVector::from(config.params);
    let mut worst = 0.0_f64;
    for (k, &h) in steps.iter().enumerate() {
        let next = kernels.rk4(&xs[k], &us[k], &p, h).unwrap();
        worst = worst.max((next - xs[k + 1]).amax());
        if k < 2 {
            // The coarse step would not do: the grid reaches the dynamics.
            let coarse = kernels.rk4(&xs[k], &us[k], &p, 0.05).unwrap();
            assert!((coarse - xs[k + 1]).amax() > 1e-4, "stage {k}");
        }
    }
    assert!(worst < 1e-9, "dynamics residual {worst:e}");

    // J = sum_k h_k ½ ||y_k − yref_k||²_W + ½ ||y_N − yref_e||²_We.
    let ocp = solver.ocp();
    let mut by_hand = 0.0;
    for (k, &h) in steps.iter().enumerate() {
        let y: Vec<f64> = xs[k].iter().chain(us[k].iter()).copied().collect();
        let w = ocp.weight(k);
        let r: Vec<f64> = y.iter().zip(ocp.yref(k).iter()).map(|(y, r)| y - r).collect();
        by_hand += 0.5 * h * (0..17).map(|i| w[(i, i)] * r[i] * r[i]).sum::<f64>();
    }
    let n = steps.len();
    let terminal = [xs[n][0], xs[n][1], xs[n][2], xs[n][6], xs[n][7], xs[n][8], xs[n][9]];
    let w_e = ocp.terminal_weight();
    by_hand += 0.5 * (0..7).map(|i| w_e[(i, i)] * (terminal[i] - ocp.yref_e()[i]).powi(2)).sum::<f64>();
    let cost = solver.cost();
    assert!((cost - by_hand).abs() <= 1e-12 * by_hand.abs(), "cost {cost:e}, by hand {by_hand:e}");
    assert!((ocp.node_time(n) - 1.0).abs() < 1e-12 && (ocp.node_time(2) - 0.02).abs() < 1e-15);
}

#[test]
fn the_shift_interpolates_on_the_grid() {
    let steps = [0.01, 0.01, 0.05, 0.05];
    let spec = BenchmarkSpec::builtin();
    let mut config = QuadrotorOcpConfig::from_spec(&spec);
    (config.horizon, config.steps) = (steps.len(), Some(steps.to_vec()));
    let mut solver = quadrotor::Solver::with_riccati(config.build().unwrap(), SqpSettings::default()).unwrap();
    // Node k's position x is k, its thrust 10 k: easy to read back.
    let xs: Vec<SVector<f64, 13>> =
        (0..=4).map(|k| SVector::from_fn(|i, _| if i == 0 { k as f64 } else { 0.0 })).collect();
    let us: Vec<SVector<f64, 4>> =
        (0..4).map(|k| SVector::from_fn(|i, _| if i == 0 { 10.0 * k as f64 } else { 0.0 })).collect();
    solver.set_initial_guess(&xs, &us).unwrap();
    solver.shift(0.01).unwrap();
    let x: Vec<f64> = solver.states().iter().map(|x| x[0]).collect();
    let u: Vec<f64> = solver.inputs().iter().map(|u| u[0]).collect();
    // t_k + 10 ms: nodes 1 and 2 exactly, then a fifth into the 50 ms
    // intervals; the last node and input are held.
    let expected_x = [1.0, 2.0, 0.8 * 2.0 + 0.2 * 3.0, 0.8 * 3.0 + 0.2 * 4.0, 4.0];
    let expected_u = [10.0, 20.0, 0.8 * 20.0 + 0.2 * 30.0, 30.0];
    for (got, want) in x.iter().zip(expected_x).chain(u.iter().zip(expected_u)) {
        assert!((got - want).abs() < 1e-12, "x {x:?}, u {u:?}");
    }
    // Across intervals: 60 ms from node 0 is four fifths into interval 2,
    // from node 1 it is node 3.
    solver.set_initial_guess(&xs, &us).unwrap();
    solver.shift(0.06).unwrap();
    let (x0, x1) = (solver.states()[0][0], solver.states()[1][0]);
    assert!((x0 - 2.8).abs() < 1e-12 && (x1 - 3.0).abs() < 1e-12, "{x0} {x1}");
    assert!(solver.shift(-0.01).is_err() && solver.shift(f64::NAN).is_err());
}

/// The benchmark's three scenarios on the RK4 plant with two 10 ms
/// intervals first: nothing is lost, every step solves, and the RMSE stays
/// within 1.5 times (or 0.5 mm of) the benchmark grid's, RTI and SQP.
#[test]
fn the_nominal_scenarios_fly_on_a_non_uniform_grid() {
    use kestrel_app::report::Summary;
    use kestrel_app::sim::{ClosedLoopConfig, Scenario, SolverMode, fly_rk4};
    let spec = BenchmarkSpec::builtin();
    for name in ["line", "circle", "lemniscate"] {
        let scenario = Scenario::builtin(&spec, name, None).unwrap().remove(0);
        for mode in [SolverMode::Rti, SolverMode::Sqp] {
            let benchmark = ClosedLoopConfig::from_spec(&spec, mode);
            let mut fine = benchmark.clone();
            fine.use_grid(&fine_then_coarse());
            let [a, b] = [&benchmark, &fine].map(|c| Summary::of(&fly_rk4(c, &scenario, |_, _| {}).unwrap()));
            println!(
                "{name} {mode}: RMSE {:.3} mm on the benchmark grid, {:.3} mm on the fine-first one",
                1e3 * a.rmse_norm_m,
                1e3 * b.rmse_norm_m
            );
            assert!(!b.lost && b.failed_steps == 0, "{name} {mode}: {b:?}");
            assert!(b.rmse_norm_m <= (1.5 * a.rmse_norm_m).max(a.rmse_norm_m + 5e-4), "{name} {mode}: {b:?} vs {a:?}");
        }
    }
}
