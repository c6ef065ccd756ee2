//! The solve path allocates nothing after construction: SQP iterations, RTI
//! preparation and feedback, shifting, with the Riccati engine, and a
//! control step through `kestrel::control` (references, warm start,
//! clipping, fallback); nor does a step of the benchmark's closed loop
//! (`kestrel_app::sim::fly`, the measured attitude's check included).
//!
//! Allocations are counted on the test's own thread (`alloc_counter`).

mod alloc_counter;

use alloc_counter::{COUNTED, allocations, counting};
use kestrel::control::{Controller, ControllerSettings};
use kestrel::nalgebra::SVector;
use kestrel::sqp::SqpSettings;
use kestrel_app::benchmark::{QuadrotorOcpConfig, benchmark_references, normalise_attitude, reference_signal};
use kestrel_app::models::{cartpole, quadrotor};
use kestrel_app::sim::{ClosedLoopConfig, EstimatorKind, Rk4Plant, Scenario, SolverMode, fly};
use kestrel_app::spec::BenchmarkSpec;

#[test]
fn solve_path_allocates_nothing() {
    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let trajectory = spec.trajectory("circle").unwrap();
    let ocp = config.build().unwrap();
    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default()).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0.fixed_rows_mut::<3>(0).copy_from(&trajectory.sample(0.0).r);
    x0[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x0, &SVector::from(config.hover_input())).unwrap();
    let hover = config.hover_input();
    let mut yref = [0.0; 17];
    let mut yref_e = [0.0; 7];

    COUNTED.with(|c| c.set(true));
    let before = allocations();
    let (mut sqp_iterations, mut rti_steps) = (0, 0);
    for step in 0..200 {
        let t = step as f64 * 0.01;
        let ocp = solver.ocp_mut();
        for k in 0..config.horizon {
            let point = trajectory.sample(t + k as f64 * config.step);
            yref[..3].copy_from_slice(point.r.as_slice());
            yref[3..6].copy_from_slice(point.v.as_slice());
            yref[6] = 1.0;
            yref[13..].copy_from_slice(&hover);
            ocp.set_yref(k, &yref).unwrap();
        }
        yref_e[..3].copy_from_slice(trajectory.sample(t + 1.0).r.as_slice());
        yref_e[3] = 1.0;
        ocp.set_yref_e(&yref_e).unwrap();
        if step % 2 == 0 {
            solver.prepare().unwrap();
            solver.feedback(x0.as_slice()).unwrap();
            rti_steps += 1;
        } else {
            solver.ocp_mut().set_x0(x0.as_slice()).unwrap();
            sqp_iterations += solver.solve().unwrap().sqp_iterations;
        }
        // Move the "plant" along the first predicted state.
        x0 = solver.states()[1];
        solver.shift(0.01).unwrap();
    }
    let during = allocations() - before;
    COUNTED.with(|c| c.set(false));
    println!("{rti_steps} RTI steps and {sqp_iterations} SQP iterations: {during} allocations");
    assert!(sqp_iterations > 100, "the loop must exercise the SQP path");
    assert_eq!(during, 0, "the solve path allocated");

    // SQP with the line search (merit evaluations on the trial point).
    let settings = SqpSettings { line_search: true, ..SqpSettings::default() };
    let mut solver = quadrotor::Solver::with_riccati(config.build().unwrap(), settings).unwrap();
    // Hover at the origin as the reference, level attitude.
    yref.fill(0.0);
    yref[6] = 1.0;
    yref[13..].copy_from_slice(&hover);
    yref_e.fill(0.0);
    yref_e[3] = 1.0;
    for k in 0..config.horizon {
        solver.ocp_mut().set_yref(k, &yref).unwrap();
    }
    solver.ocp_mut().set_yref_e(&yref_e).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x0, &SVector::from(config.hover_input())).unwrap();
    COUNTED.with(|c| c.set(true));
    let before = allocations();
    let mut line_search_iterations = 0;
    for step in 0..20 {
        x0[quadrotor::state::PX] = 0.05 * (step as f64).sin();
        solver.ocp_mut().set_x0(x0.as_slice()).unwrap();
        line_search_iterations += solver.solve().unwrap().sqp_iterations;
    }
    let during = allocations() - before;
    COUNTED.with(|c| c.set(false));
    println!("{line_search_iterations} SQP iterations with the line search: {during} allocations");
    assert!(line_search_iterations >= 20);
    assert_eq!(during, 0, "the line search allocated");

    // A control loop through the runtime's Controller and References, in
    // both modes, with a rejected (NaN) measurement taking the fallback.
    for settings in
        [ControllerSettings::rti(0.01, SVector::from(hover)), ControllerSettings::sqp(0.01, SVector::from(hover))]
    {
        let solver = quadrotor::Solver::with_riccati(config.build().unwrap(), SqpSettings::default()).unwrap();
        let mut controller = Controller::new(solver, settings).unwrap();
        let mut references = benchmark_references(hover[0]).unwrap();
        let mut x = SVector::<f64, 13>::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&trajectory.sample(0.0).r);
        x[quadrotor::state::QW] = 1.0;
        controller.reset(&x, &SVector::from(hover)).unwrap();
        let mut nan = x;
        nan[0] = f64::NAN;
        COUNTED.with(|c| c.set(true));
        let before = allocations();
        let (mut solved, mut fallbacks) = (0, 0);
        for step in 0..100 {
            let t = step as f64 * 0.01;
            let ocp = controller.begin_step().unwrap();
            references.fill(ocp, |k| t + k as f64 * config.step, reference_signal(&trajectory)).unwrap();
            controller.prepare();
            let measured = if step == 50 { &nan } else { &x };
            let control = controller.feedback(measured.as_slice());
            match control.result {
                Ok(_) => solved += 1,
                Err(_) => fallbacks += 1,
            }
            x = controller.solver().states()[1];
        }
        let during = allocations() - before;
        COUNTED.with(|c| c.set(false));
        println!("{:?} controller: {solved} steps solved, {fallbacks} fallbacks: {during} allocations", settings.mode);
        assert_eq!((solved, fallbacks), (99, 1));
        assert_eq!(during, 0, "the controller's step allocated");
    }

    // The counter sees an allocation on this thread.
    COUNTED.with(|c| c.set(true));
    let before = allocations();
    std::hint::black_box(vec![0u8; 64]);
    let counted = allocations() - before;
    COUNTED.with(|c| c.set(false));
    assert_eq!(counted, 1, "the counting allocator must count");
}

/// A closed-loop run allocates as much for 10 control steps as for 100:
/// its log up front, nothing per step; on the benchmark's grid and on a
/// non-uniform one (whose shift interpolates on the grid), the latter
/// with Levenberg-Marquardt damping and the gated estimator.
#[test]
fn a_closed_loop_step_allocates_nothing() {
    let spec = BenchmarkSpec::builtin();
    let fine_first = [vec![0.01; 2], vec![0.05; 20]].concat();
    for (mode, grid) in [
        (SolverMode::Rti, None),
        (SolverMode::Sqp, None),
        (SolverMode::Rti, Some(&fine_first)),
        (SolverMode::Sqp, Some(&fine_first)),
    ] {
        let mut config = ClosedLoopConfig::from_spec(&spec, mode);
        if let Some(steps) = grid {
            config.use_grid(steps);
            config.levenberg_marquardt = 1.0;
            // The estimator with its innovation gate, tested at every step.
            config.estimator = EstimatorKind::Ekf;
            config.estimator_gate = Some(20.0);
        }
        let run = |duration: f64| {
            let mut scenario = Scenario::builtin(&spec, "circle", None).unwrap().remove(0);
            scenario.duration = duration;
            let solver = config.riccati_solver().unwrap();
            let mut plant =
                Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start()).unwrap();
            let (log, during) = counting(|| fly(&config, &scenario, solver, &mut plant, |_, _| {}).unwrap());
            assert!(log.errors.is_empty(), "{mode}: {:?}", log.errors);
            (log.steps.len(), during)
        };
        let (short, long) = (run(0.1), run(1.0));
        let grid = if grid.is_some() { "non-uniform grid" } else { "benchmark grid" };
        println!(
            "{mode}, {grid}: {} steps: {} allocations, {} steps: {} allocations",
            short.0, short.1, long.0, long.1
        );
        assert_eq!((short.0, long.0), (10, 100));
        assert_eq!(short.1, long.1, "{mode}, {grid}: a closed-loop step allocated");
    }

    // The check of each measurement, on a quaternion it normalises.
    let mut x = [0.0; quadrotor::NX];
    x[quadrotor::state::QW] = 1.0005;
    let (checked, during) = counting(|| normalise_attitude(&mut x));
    assert!(checked.unwrap().normalised);
    assert_eq!(during, 0, "the attitude check allocated");
}

/// Soft rows and a path constraint (the soft tilt row, soft thrust bounds)
/// through SQP with the line search, RTI and shifting: no allocation either.
#[test]
fn soft_rows_and_path_constraints_allocate_nothing() {
    use kestrel::Model;
    use kestrel::ocp::{SoftPenalty, SoftRow, SoftRows};
    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let rows = <quadrotor::Quadrotor as Model<13, 4, { quadrotor::NP }>>::CONSTRAINTS;
    let soft =
        SoftRows { input: vec![quadrotor::input::FZ], general: vec![0], general_e: vec![0], ..SoftRows::default() };
    let mut ocp = config.build().unwrap().with_constraints(rows).unwrap().with_soft_rows(soft).unwrap();
    ocp.set_all_soft_penalties(SoftRow::General(0), SoftPenalty::both_sides(100.0, 1000.0)).unwrap();
    ocp.set_all_soft_penalties(SoftRow::Input(quadrotor::input::FZ), SoftPenalty::both_sides(10.0, 100.0)).unwrap();
    let settings = SqpSettings { line_search: true, ..SqpSettings::default() };
    let mut solver = quadrotor::Solver::with_riccati(ocp, settings).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x0, &SVector::from(config.hover_input())).unwrap();
    COUNTED.with(|c| c.set(true));
    let before = allocations();
    let mut iterations = 0;
    for step in 0..40 {
        // Tilted starts, so the tilt row is near its limit.
        x0[quadrotor::state::QW] = (0.5f64).cos();
        x0[quadrotor::state::QX] = (0.5f64).sin() * (step as f64).cos();
        x0[quadrotor::state::QY] = (0.5f64).sin() * (step as f64).sin();
        if step % 2 == 0 {
            solver.ocp_mut().set_x0(x0.as_slice()).unwrap();
            iterations += solver.solve().unwrap().sqp_iterations;
        } else {
            solver.prepare().unwrap();
            solver.feedback(x0.as_slice()).unwrap();
        }
        solver.shift(0.01).unwrap();
    }
    let during = allocations() - before;
    COUNTED.with(|c| c.set(false));
    println!("{iterations} SQP iterations with soft rows and the tilt row: {during} allocations");
    assert!(iterations >= 20);
    assert_eq!(during, 0, "soft rows or path constraints allocated");
}

/// The exact Hessian (dynamics and tilt-row curvature, blocks mirrored after
/// a failed factorisation) and a declared nonlinear cost (the cart-pole's
/// general and least-squares ones) through SQP with the line search and RTI:
/// no allocation either.
#[test]
fn the_exact_hessian_and_declared_costs_allocate_nothing() {
    use kestrel::Model;
    use kestrel::sqp::HessianApproximation;
    let exact = SqpSettings { hessian: HessianApproximation::Exact, line_search: true, ..SqpSettings::default() };

    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let rows = <quadrotor::Quadrotor as Model<13, 4, { quadrotor::NP }>>::CONSTRAINTS;
    let ocp = config.build().unwrap().with_constraints(rows).unwrap();
    let mut solver = quadrotor::Solver::with_riccati(ocp, exact.clone()).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x0, &SVector::from(config.hover_input())).unwrap();
    solver.solve().unwrap();
    let (iterations, during) = counting(|| {
        let mut iterations = 0;
        for step in 0..20 {
            x0[quadrotor::state::PX] = 0.3 * (step as f64).cos();
            x0[quadrotor::state::QW] = (0.4f64).cos();
            x0[quadrotor::state::QX] = (0.4f64).sin();
            if step % 2 == 0 {
                solver.ocp_mut().set_x0(x0.as_slice()).unwrap();
                iterations += solver.solve().unwrap().sqp_iterations;
            } else {
                solver.prepare().unwrap();
                solver.feedback(x0.as_slice()).unwrap();
            }
            solver.shift(0.01).unwrap();
        }
        iterations
    });
    println!("quadrotor, exact Hessian: {iterations} SQP iterations, {during} allocations");
    assert!(iterations >= 10);
    assert_eq!(during, 0, "the exact Hessian allocated");

    let costs = <cartpole::Cartpole as Model<4, 1, 4>>::COSTS;
    for cost in costs {
        let mut ocp = cartpole::Ocp::new(30, 0.05, &cartpole::Cartpole::DEFAULT_PARAMETERS, vec![], 0)
            .unwrap()
            .with_cost(cost)
            .unwrap();
        ocp.set_all_input_bounds(&[-8.0], &[8.0]).unwrap();
        let mut solver = cartpole::Solver::with_riccati(ocp, exact.clone()).unwrap();
        let (iterations, during) = counting(|| {
            let mut iterations = 0;
            for step in 0..10 {
                let x0 = [0.2, 1.0 + 0.1 * step as f64, 0.0, 0.0];
                solver.ocp_mut().set_x0(&x0).unwrap();
                iterations += solver.solve().unwrap().sqp_iterations;
                solver.prepare().unwrap();
                solver.feedback(&x0).unwrap();
                solver.shift(0.01).unwrap();
            }
            iterations
        });
        println!("cart-pole, cost `{}`: {iterations} SQP iterations, {during} allocations", cost.name);
        assert!(iterations >= 10);
        assert_eq!(during, 0, "cost `{}` allocated", cost.name);
    }
}

/// The constrained OCP built from the model file's declaration (linear rotor
/// rows, soft tilt and floor), bounds changed by row name between solves,
/// and a solve that fails on a non-finite row (reported by its name): no
/// allocation either.
#[test]
fn the_declared_constrained_ocp_and_its_row_named_errors_allocate_nothing() {
    use kestrel::ModelError;
    use kestrel::sqp::SolverError;
    let spec = BenchmarkSpec::builtin();
    let config = kestrel_app::benchmark::ConstrainedOcpConfig::from_spec(&spec).unwrap();
    let n = config.base.horizon;
    let mut solver = quadrotor::Solver::with_riccati(config.build().unwrap(), SqpSettings::default()).unwrap();
    let mut x0 = SVector::<f64, 13>::zeros();
    x0[quadrotor::state::QW] = 1.0;
    let hover = SVector::from(config.base.hover_input());
    let mut far = vec![x0; n + 1];
    far[n][quadrotor::state::QX] = 1e200;
    let us = vec![hover; n];
    solver.set_constant_guess(&x0, &hover).unwrap();
    solver.solve().unwrap();
    let (iterations, during) = counting(|| {
        let mut iterations = 0;
        for step in 0..10 {
            x0[quadrotor::state::PZ] = 0.05 * step as f64;
            x0[quadrotor::state::QW] = (0.6f64).cos();
            x0[quadrotor::state::QX] = (0.6f64).sin();
            let ocp = solver.ocp_mut();
            ocp.set_x0(x0.as_slice()).unwrap();
            ocp.set_bounds(1 + step, "tilt", 0.6 + 0.01 * step as f64, f64::INFINITY).unwrap();
            ocp.set_bounds(step, "rotor1", 0.0, config.f_max * 0.9).unwrap();
            iterations += solver.solve().unwrap().sqp_iterations;
            solver.shift(0.01).unwrap();
        }
        solver.set_initial_guess(&far, &us).unwrap();
        let failed = solver.solve();
        assert!(
            matches!(failed, Err(SolverError::Model { source: ModelError::NonFiniteRow { row: "tilt", .. }, .. })),
            "{failed:?}"
        );
        iterations
    });
    println!("declared constrained OCP: {iterations} SQP iterations, {during} allocations");
    assert!(iterations >= 10);
    assert_eq!(during, 0, "the declared OCP, a by-name setter or a row-named error allocated");
}
