//! The flight recorder: a closed loop forced to stop its SQP early (one
//! iteration per step, or a time budget), or whose QPs fail, writes each
//! such step's solver input and the solver state it started from (warm
//! start included); `kestrel solve` on a file (the binary, and the library
//! function it calls) reproduces the recorded status and solution bit for
//! bit, for warm-started SQP and RTI steps; the number of files stops at the
//! cap. The runtime's warm-start API underneath: restore-then-solve repeats
//! a solve to the bit, bad states are refused with typed errors.

mod alloc_counter;

use std::path::{Path, PathBuf};
use std::process::Command;

use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::SolveReport;
use kestrel::warm_start::{QpWarmStart, WarmStartError};
use serde_json::Value;

use kestrel_app::instance::{Instance, QpRecord, QpWarmStartRecord, SolveOverrides, solve};
use kestrel_app::models::quadrotor;
use kestrel_app::sim::plant::Rk4Plant;
use kestrel_app::sim::recorder::RecorderConfig;
use kestrel_app::sim::scenario::Scenario;
use kestrel_app::sim::{ClosedLoopConfig, RunLog, SolverMode, StepStatus, fly};
use kestrel_app::spec::BenchmarkSpec;

mod scratch;
use scratch::Scratch;

/// Flies `steps` periods of `scenario` with the recorder on (all files
/// up to `cap`) and the Riccati engine with `riccati`.
fn fly_with(
    dir: &Path,
    scenario: &str,
    mode: SolverMode,
    steps: usize,
    riccati: RiccatiSettings,
    exact_replay: bool,
    adjust: impl FnOnce(&mut ClosedLoopConfig),
) -> RunLog {
    let spec = BenchmarkSpec::builtin();
    let mut scenario = Scenario::builtin(&spec, scenario, None).unwrap().remove(0);
    let mut config = ClosedLoopConfig::from_spec(&spec, mode);
    scenario.duration = steps as f64 * config.control_period;
    adjust(&mut config);
    let record = QpRecord::Riccati((&riccati).into());
    config.recorder =
        Some(RecorderConfig { exact_replay, ..RecorderConfig::new(dir.join("recorder"), record.clone()) });
    let solver = record.solver(config.ocp.build().unwrap(), config.sqp_settings()).unwrap();
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start()).unwrap();
    fly(&config, &scenario, solver, &mut plant, |_, _| {}).unwrap()
}

/// The line in SQP, warm-started as the loop flies it unless `exact_replay`.
fn fly_recorded(dir: &Path, steps: usize, exact_replay: bool, adjust: impl FnOnce(&mut ClosedLoopConfig)) -> RunLog {
    let riccati = RiccatiSettings { warm_start: !exact_replay, ..RiccatiSettings::realtime() };
    fly_with(dir, "line", SolverMode::Sqp, steps, riccati, exact_replay, adjust)
}

fn file(dir: &Path, step: usize) -> PathBuf {
    dir.join("recorder").join(format!("step-{step}.json"))
}

/// Every f64 of `a` equals the one of `b` (`==`, so bit for bit but for
/// the sign of zero).
fn same_rows(what: &str, a: &[Vec<f64>], b: &[Vec<f64>]) {
    assert_eq!(a.len(), b.len(), "{what}: rows");
    for (k, (ra, rb)) in a.iter().zip(b).enumerate() {
        assert_eq!(ra.len(), rb.len(), "{what}[{k}]: length");
        for (j, (x, y)) in ra.iter().zip(rb).enumerate() {
            assert!(x == y, "{what}[{k}][{j}]: replay {x:e} != recorded {y:e}");
        }
    }
}

/// Whether the file's QP warm start is the Riccati engine's (the step
/// started from the last step's QP solution, not cold).
fn qp_warm(instance: &Instance) -> bool {
    matches!(instance.warm_start.as_ref().map(|w| &w.qp), Some(QpWarmStartRecord::Riccati(_)))
}

/// Replays a recorded SQP file through the library and checks it against
/// the flight's result in the file: status, iterations, X, U, cost and KKT
/// residual, every f64 with `==`.
fn replay_matches(path: &Path, expected_status: &str) {
    let spec = BenchmarkSpec::builtin();
    let instance = Instance::load(path).unwrap();
    let recorded = instance.recorded.as_ref().expect("a recorder file says where it came from");
    assert_eq!(recorded["reproducible"], Value::Bool(true), "{}", path.display());
    let solved = solve(&spec, &instance, &path.display().to_string(), &SolveOverrides::default()).unwrap();
    assert_eq!(solved.output.status, expected_status, "{}", path.display());
    assert_eq!(Some(serde_json::json!(solved.output.sqp_iterations)), instance.sqp_iterations);
    assert_eq!(Some(serde_json::json!(solved.output.qp_iterations)), instance.qp_iterations, "{}", path.display());
    same_rows("X", &solved.output.x, instance.x.as_ref().unwrap());
    same_rows("U", &solved.output.u, instance.u.as_ref().unwrap());
    assert!(solved.output.cost == instance.cost.unwrap(), "cost");
    let kkt = instance.kkt_residual.as_ref().and_then(Value::as_f64).expect("the recorded KKT residual");
    assert!(solved.output.kkt_residual == kkt, "{}: KKT residual", path.display());
}

fn rows_of(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()).collect()
}

/// `kestrel solve <path>` as a user runs it; returns (replay, recorded).
fn replay_with_binary(scratch: &Scratch, path: &Path) -> (Value, Value) {
    let out = scratch.path("replay.json");
    let run = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["solve", path.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let replay: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let recorded: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    (replay, recorded)
}

/// One SQP iteration per step, warm-started from the last step as the loop
/// flies (multipliers and the Riccati warm start carried over): every step
/// stops at the iteration limit and is recorded, the first 20 (the cap) as
/// files; each replays bit for bit, through the library and through
/// `kestrel solve`. The same file without its `warm_start` (a file of an
/// older version) still loads and solves, but cold: other QP iterations.
#[test]
fn warm_started_sqp_steps_replay_bit_for_bit_and_stop_at_the_cap() {
    let scratch = Scratch::new("sqp");
    let steps = 25;
    let log = fly_recorded(&scratch.0, steps, false, |c| c.sqp_max_iter = 1);
    let limited: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::MaxIterations).map(|(i, _)| i).collect();
    assert_eq!(limited.len(), steps, "every step stops after its one iteration");
    let stats = log.recorder.as_ref().unwrap();
    assert_eq!(stats.written, limited[..20].to_vec(), "the first 20 steps are written");
    assert_eq!(stats.not_written, steps - 20);
    assert!(stats.write_errors.is_empty());
    let files = std::fs::read_dir(scratch.0.join("recorder")).unwrap().count();
    assert_eq!(files, 20, "the cap");
    for &k in &stats.written {
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        // The first step starts cold; every later one from the last QP solution.
        assert_eq!(qp_warm(&instance), k > 0, "step {k}");
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }

    // The command line, on a step in the middle of the run.
    let path = file(&scratch.0, 12);
    let (replay, recorded) = replay_with_binary(&scratch, &path);
    assert_eq!(replay["status"], recorded["status"]);
    assert_eq!(replay["sqp_iterations"], recorded["sqp_iterations"]);
    assert_eq!(replay["qp_iterations"], recorded["qp_iterations"]);
    same_rows("X", &rows_of(&replay["X"]), &rows_of(&recorded["X"]));
    same_rows("U", &rows_of(&replay["U"]), &rows_of(&recorded["U"]));
    assert!(replay["cost"].as_f64() == recorded["cost"].as_f64());
    assert!(replay["kkt_residual"].as_f64() == recorded["kkt_residual"].as_f64());

    // Without the state: loads and solves as before, from a cold QP.
    let mut cold = Instance::load(&path).unwrap();
    cold.warm_start = None;
    let spec = BenchmarkSpec::builtin();
    let solved = solve(&spec, &cold, "cold", &SolveOverrides::default()).unwrap();
    assert_eq!(solved.output.status, "max_iterations");
    assert_ne!(Some(serde_json::json!(solved.output.qp_iterations)), cold.qp_iterations, "a cold QP takes longer");
}

/// On a non-uniform grid the file carries the grid (`steps`), and the
/// replay solves on it, bit for bit.
#[test]
fn steps_on_a_non_uniform_grid_replay_bit_for_bit() {
    let scratch = Scratch::new("grid");
    let grid = [vec![0.01; 2], vec![0.05; 20]].concat();
    // With Levenberg-Marquardt damping, which the file keeps too.
    let log = fly_recorded(&scratch.0, 6, false, |c| {
        c.sqp_max_iter = 1;
        c.levenberg_marquardt = 0.5;
        c.use_grid(&grid);
    });
    let stats = log.recorder.as_ref().unwrap();
    assert_eq!(stats.written, (0..6).collect::<Vec<_>>());
    for &k in &stats.written {
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        assert_eq!(instance.steps.as_deref(), Some(grid.as_slice()), "step {k}");
        assert_eq!(instance.settings.as_ref().unwrap().levenberg_marquardt, 0.5, "step {k}");
        assert_eq!(instance.horizon(), grid.len());
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }
}

/// A step stopped by its time budget is recorded with the iteration at
/// which it stopped as `max_iter` and its warm start: the replay reaches
/// the same iterate and says `max_iterations`.
#[test]
fn budget_capped_steps_replay_with_their_iteration_count() {
    let scratch = Scratch::new("budget");
    let log = fly_recorded(&scratch.0, 5, false, |c| {
        c.sqp_time_limit = Some(std::time::Duration::from_nanos(1));
        c.sqp_max_iter = 50;
    });
    let stats = log.recorder.as_ref().unwrap();
    let capped: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::TimeLimit).map(|(i, _)| i).collect();
    assert!(capped.iter().any(|&k| k > 0), "a 1 ns budget stops the SQP after its first iteration");
    for &k in &capped {
        assert!(stats.written.contains(&k));
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        assert_eq!(instance.status, Some(Value::from("time_limit")));
        assert_eq!(instance.settings.as_ref().unwrap().max_iter, log.steps[k].sqp_iterations);
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }
}

/// `[recorder] exact_replay` still flies every step cold: zero multipliers
/// and a Riccati engine without warm start; its files replay bit for bit.
#[test]
fn exact_replay_flies_cold_and_replays() {
    let scratch = Scratch::new("exact");
    let log = fly_recorded(&scratch.0, 4, true, |c| c.sqp_max_iter = 1);
    let stats = log.recorder.as_ref().unwrap();
    assert_eq!(stats.written, vec![0, 1, 2, 3]);
    for k in 0..4 {
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        let warm = instance.warm_start.as_ref().unwrap();
        assert!(!qp_warm(&instance), "step {k}: a cold QP");
        assert!(warm.multipliers.pi.iter().flatten().all(|&v| v == 0.0), "step {k}: zero multipliers");
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }
}

/// Converged steps are not recorded.
#[test]
fn converged_steps_write_nothing() {
    let scratch = Scratch::new("converged");
    let log = fly_recorded(&scratch.0, 5, false, |_| {});
    assert!(log.steps.iter().all(|s| s.status == StepStatus::Converged));
    let stats = log.recorder.as_ref().unwrap();
    assert!(stats.written.is_empty() && stats.not_written == 0);
    assert!(!scratch.0.join("recorder").exists());
}

/// RTI with exact replay and a QP engine allowed one iteration: the QP
/// fails, the step is recorded as failed, and the replay of its file fails
/// with the same error.
#[test]
fn failed_rti_steps_replay_to_the_same_error() {
    let scratch = Scratch::new("rti");
    let riccati = RiccatiSettings { warm_start: false, max_iter: 1, ..RiccatiSettings::realtime() };
    let log = fly_with(&scratch.0, "line", SolverMode::Rti, 5, riccati, true, |_| {});
    let failed: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::Failed).map(|(i, _)| i).collect();
    assert!(!failed.is_empty(), "one QP iteration does not solve the QP");
    assert_eq!(log.recorder.as_ref().unwrap().written, failed);
    let spec = BenchmarkSpec::builtin();
    for &k in &failed {
        let path = file(&scratch.0, k);
        let instance = Instance::load(&path).unwrap();
        let recorded = instance.recorded.clone().unwrap();
        assert_eq!(recorded["status"], Value::from("failed"));
        let error = recorded["error"].as_str().unwrap().to_owned();
        let replay = solve(&spec, &instance, "step", &SolveOverrides::default()).expect_err("the replay fails too");
        assert_eq!(replay.to_string(), format!("step: {error}"), "step {k}");
    }
}

/// RTI warm-started as the loop flies it (multipliers, the Riccati warm
/// start, the speculative QP of prepare and the hot-started feedback) on
/// the infeasible reference with a QP engine allowed five iterations: the
/// QPs that need more fail, among them steps right after a successful one,
/// which start from its QP solution. Each file replays (prepare, then
/// feedback) to the same error, through the library and `kestrel solve`.
#[test]
fn warm_started_failed_rti_steps_replay_to_the_same_error() {
    let scratch = Scratch::new("rti-warm");
    let riccati = RiccatiSettings { max_iter: 5, ..RiccatiSettings::realtime() };
    let log = fly_with(&scratch.0, "infeasible", SolverMode::Rti, 60, riccati, false, |_| {});
    let failed: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::Failed).map(|(i, _)| i).collect();
    let stats = log.recorder.as_ref().unwrap();
    assert_eq!(stats.written, failed[..failed.len().min(20)].to_vec());
    let spec = BenchmarkSpec::builtin();
    let mut warm = 0;
    for &k in &stats.written {
        let path = file(&scratch.0, k);
        let instance = Instance::load(&path).unwrap();
        let recorded = instance.recorded.clone().unwrap();
        assert_eq!(recorded["reproducible"], Value::Bool(true), "step {k}");
        warm += usize::from(qp_warm(&instance));
        assert!(instance.warm_start.as_ref().unwrap().x0_prepare.is_some(), "step {k}: the preparation's x̂");
        let error = recorded["error"].as_str().unwrap().to_owned();
        let replay = solve(&spec, &instance, "step", &SolveOverrides::default()).expect_err("the replay fails too");
        assert_eq!(replay.to_string(), format!("step: {error}"), "step {k}");
    }
    assert!(warm > 0, "some failed steps started from the last step's QP solution");
    let k = *stats.written.iter().find(|&&k| qp_warm(&Instance::load(&file(&scratch.0, k)).unwrap())).unwrap();
    let path = file(&scratch.0, k);
    let run = Command::new(env!("CARGO_BIN_EXE_kestrel")).args(["solve", path.to_str().unwrap()]).output().unwrap();
    assert!(!run.status.success(), "the binary's replay fails too");
    let recorded: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains(recorded["recorded"]["error"].as_str().unwrap()), "{stderr}");
}

/// A quadrotor solver for the benchmark OCP with the real-time Riccati
/// engine (warm start and hot start on), at hover 0.3 m off the origin.
fn benchmark_solver() -> quadrotor::Solver {
    let spec = BenchmarkSpec::builtin();
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let mut solver = config.riccati_solver().unwrap();
    let mut x = SVector::<f64, { quadrotor::NX }>::zeros();
    x[quadrotor::state::PX] = 0.3;
    x[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x, &SVector::from(config.ocp.hover_input())).unwrap();
    solver
}

/// A solver like `a` (same OCP data, settings and engine settings), new.
fn twin(a: &quadrotor::Solver) -> quadrotor::Solver {
    quadrotor::Solver::with_riccati_settings(a.ocp().clone(), a.settings().clone(), RiccatiSettings::realtime())
        .unwrap()
}

/// The iterates and reports of two solvers are the same to the bit.
fn same_solve(step: usize, a: &quadrotor::Solver, b: &quadrotor::Solver, ra: &SolveReport, rb: &SolveReport) {
    assert_eq!(ra.status, rb.status, "step {step}");
    assert_eq!(ra.sqp_iterations, rb.sqp_iterations, "step {step}");
    assert_eq!(ra.qp_iterations, rb.qp_iterations, "step {step}");
    assert_eq!(ra.qp_factorizations, rb.qp_factorizations, "step {step}");
    assert!(ra.residuals == rb.residuals, "step {step}: residuals");
    let rows = |s: &quadrotor::Solver| -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        (
            s.states().iter().map(|x| x.as_slice().to_vec()).collect(),
            s.inputs().iter().map(|u| u.as_slice().to_vec()).collect(),
        )
    };
    let ((xa, ua), (xb, ub)) = (rows(a), rows(b));
    same_rows(&format!("step {step}: X"), &xb, &xa);
    same_rows(&format!("step {step}: U"), &ub, &ua);
    // And the state the next step starts from.
    assert_eq!(a.warm_start().unwrap(), b.warm_start().unwrap(), "step {step}: the next warm start");
}

/// The runtime API a replay rests on, in a hand-written loop: before each
/// step the state is read from the flying solver and restored into a new
/// one with the same OCP data; the new one's step (RTI: prepare, with its
/// speculative QP, then the hot-started feedback; SQP: solve) is the same
/// to the bit. Without the restore the QP iterations differ.
#[test]
fn a_restored_state_repeats_rti_and_sqp_steps_bit_for_bit() {
    let mut a = benchmark_solver();
    let mut x0 = a.states()[0];
    let (mut hot, mut warm_cold_differ) = (0, false);
    for step in 0..12 {
        if step > 0 {
            a.shift_with_prediction(0.01).unwrap();
            // The "plant" lands near the prediction.
            x0 = a.states()[0];
            x0[quadrotor::state::PY] += 1e-3;
        }
        let warm = a.warm_start().unwrap();
        assert_eq!(matches!(warm.qp, QpWarmStart::Riccati(_)), step > 0, "step {step}");
        let mut b = twin(&a);
        b.set_warm_start(&warm).unwrap();
        let mut cold = twin(&a);
        cold.set_initial_guess(a.states(), a.inputs()).unwrap();
        let (ra, rb, rc) = if step % 3 == 2 {
            for s in [&mut a, &mut b, &mut cold] {
                s.ocp_mut().set_x0(x0.as_slice()).unwrap();
            }
            (a.solve().unwrap(), b.solve().unwrap(), cold.solve().unwrap())
        } else {
            let (pa, pb) = (a.prepare().unwrap(), b.prepare().unwrap());
            assert_eq!(pa.qp_iterations, pb.qp_iterations, "step {step}: the speculative QP");
            cold.prepare().unwrap();
            let (fa, fb) = (a.feedback(x0.as_slice()).unwrap(), b.feedback(x0.as_slice()).unwrap());
            hot += usize::from(fa.qp_factorizations == 0);
            (fa, fb, cold.feedback(x0.as_slice()).unwrap())
        };
        same_solve(step, &a, &b, &ra, &rb);
        warm_cold_differ |= rc.qp_iterations != ra.qp_iterations;
    }
    assert!(hot > 0, "some feedbacks were hot-started (no factorisation)");
    assert!(warm_cold_differ, "the QP warm start changes the iteration counts");
}

/// A restore with wrong dimensions, a NaN or another engine's state is
/// refused with a typed error naming the field; the solver is unchanged
/// and solves as if it had never been given the bad state. Reading the
/// state between prepare and feedback is refused. Reading into a buffer
/// of the right shapes and restoring allocate nothing.
#[test]
fn bad_warm_starts_are_refused_and_the_solver_still_solves() {
    let mut a = benchmark_solver();
    a.solve().unwrap();
    a.shift(0.01).unwrap();
    let good = a.warm_start().unwrap();
    let mut reference = twin(&a);
    reference.set_warm_start(&good).unwrap();

    let mut short = good.clone();
    short.x.pop();
    let mut long_row = good.clone();
    long_row.multipliers.pi[3].push(0.0);
    let mut nan = good.clone();
    nan.multipliers.lam_ubu[2][1] = f64::NAN;
    let mut qp_nan = good.clone();
    let QpWarmStart::Riccati(r) = &mut qp_nan.qp else { panic!("a warm QP after a solve") };
    r.lam_l[5][0] = f64::INFINITY;
    let mut qp_rows = good.clone();
    let QpWarmStart::Riccati(r) = &mut qp_rows.qp else { panic!("a warm QP after a solve") };
    r.t_u.pop();

    let check = |e: WarmStartError, expected: &str| {
        let text = e.to_string();
        assert!(text.contains(expected), "{text}");
        e
    };
    let mut b = twin(&a);
    b.set_warm_start(&good).unwrap();
    let e = check(b.set_warm_start(&short).unwrap_err(), "`x`");
    assert!(matches!(e, WarmStartError::Dimension { what: "x", stage: None, .. }), "{e:?}");
    let e = check(b.set_warm_start(&long_row).unwrap_err(), "`pi` at stage 3");
    assert!(matches!(e, WarmStartError::Dimension { what: "pi", stage: Some(3), .. }), "{e:?}");
    let e = check(b.set_warm_start(&nan).unwrap_err(), "`lam_ubu` at stage 2, entry 1");
    assert!(matches!(e, WarmStartError::NonFinite { what: "lam_ubu", stage: 2, index: 1, .. }), "{e:?}");
    let e = check(b.set_warm_start(&qp_nan).unwrap_err(), "`lam_l` at stage 5");
    assert!(matches!(e, WarmStartError::NonFinite { what: "lam_l", stage: 5, .. }), "{e:?}");
    let e = check(b.set_warm_start(&qp_rows).unwrap_err(), "`t_u`");
    assert!(matches!(e, WarmStartError::Dimension { what: "t_u", stage: None, .. }), "{e:?}");
    // The Clarabel engine has no warm start of the Riccati engine's kind.
    let mut clarabel = quadrotor::Solver::with_clarabel(a.ocp().clone(), a.settings().clone()).unwrap();
    let e = check(clarabel.set_warm_start(&good).unwrap_err(), "clarabel");
    assert!(matches!(e, WarmStartError::Engine { engine: "clarabel", .. }), "{e:?}");
    clarabel.solve().expect("Clarabel still solves");

    // Unchanged by the refusals: the same solve as the reference's.
    assert_eq!(b.warm_start().unwrap(), good);
    let (rb, rr) = (b.solve().unwrap(), reference.solve().unwrap());
    same_solve(0, &reference, &b, &rr, &rb);

    // Between prepare and feedback the state includes the preparation.
    b.shift(0.01).unwrap();
    b.prepare().unwrap();
    assert!(matches!(b.warm_start(), Err(WarmStartError::Prepared)));
    let x0 = b.ocp().x0().as_slice().to_vec();
    b.feedback(&x0).expect("the refusal does not disturb the step");

    // Into a buffer of the right shapes, and back: no allocation.
    let mut buffer = b.warm_start().unwrap();
    let (read, allocations) = alloc_counter::counting(|| b.warm_start_into(&mut buffer));
    read.unwrap();
    assert_eq!(allocations, 0, "reading into a buffer of the right shapes");
    let (restored, allocations) = alloc_counter::counting(|| b.set_warm_start(&buffer));
    restored.unwrap();
    assert_eq!(allocations, 0, "restoring");
}
