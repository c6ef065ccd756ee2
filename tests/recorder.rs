//! The flight recorder: a closed loop forced to stop its SQP early (one
//! iteration per step, or a time budget) writes each such step's solver
//! input; `kestrel solve` on a file (the binary, and the library function
//! it calls) reproduces the recorded status and solution bit for bit; the
//! number of files stops at the cap.

use std::path::{Path, PathBuf};
use std::process::Command;

use kestrel::qp::riccati::RiccatiSettings;
use serde_json::Value;

use kestrel_app::instance::{Instance, QpRecord, SolveOverrides, solve};
use kestrel_app::sim::plant::Rk4Plant;
use kestrel_app::sim::recorder::RecorderConfig;
use kestrel_app::sim::scenario::Scenario;
use kestrel_app::sim::{ClosedLoopConfig, RunLog, SolverMode, StepStatus, fly};
use kestrel_app::spec::BenchmarkSpec;

mod scratch;
use scratch::Scratch;

/// Flies `steps` periods of the line with the recorder on.
fn fly_recorded(
    dir: &Path,
    mode: SolverMode,
    steps: usize,
    exact_replay: bool,
    adjust: impl FnOnce(&mut ClosedLoopConfig),
) -> RunLog {
    let spec = BenchmarkSpec::builtin();
    let mut scenario = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    let mut config = ClosedLoopConfig::from_spec(&spec, mode);
    scenario.duration = steps as f64 * config.control_period;
    adjust(&mut config);
    let riccati = RiccatiSettings { warm_start: !exact_replay, ..RiccatiSettings::realtime() };
    let record = QpRecord::Riccati((&riccati).into());
    config.recorder =
        Some(RecorderConfig { exact_replay, ..RecorderConfig::new(dir.join("recorder"), record.clone()) });
    let solver = record.solver(config.ocp.build().unwrap(), config.sqp_settings()).unwrap();
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start()).unwrap();
    fly(&config, &scenario, solver, &mut plant, |_, _| {}).unwrap()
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

/// Replays a recorded file through the library and checks it against the
/// flight's result in the file.
fn replay_matches(path: &Path, expected_status: &str) {
    let spec = BenchmarkSpec::builtin();
    let instance = Instance::load(path).unwrap();
    let recorded = instance.recorded.as_ref().expect("a recorder file says where it came from");
    assert_eq!(recorded["reproducible"], Value::Bool(true), "{}", path.display());
    let solved = solve(&spec, &instance, &path.display().to_string(), &SolveOverrides::default()).unwrap();
    assert_eq!(solved.output.status, expected_status, "{}", path.display());
    assert_eq!(Some(serde_json::json!(solved.output.sqp_iterations)), instance.sqp_iterations);
    same_rows("X", &solved.output.x, instance.x.as_ref().unwrap());
    same_rows("U", &solved.output.u, instance.u.as_ref().unwrap());
    assert!(solved.output.cost == instance.cost.unwrap(), "cost");
}

fn rows_of(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()).collect()
}

/// One SQP iteration per step: every step stops at the iteration limit
/// and is recorded, the first 20 (the cap) as files; each replays bit for
/// bit, through the library and through `kestrel solve`.
#[test]
fn non_converged_sqp_steps_replay_bit_for_bit_and_stop_at_the_cap() {
    let scratch = Scratch::new("sqp");
    let steps = 25;
    let log = fly_recorded(&scratch.0, SolverMode::Sqp, steps, true, |c| c.sqp_max_iter = 1);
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
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }

    // The command line, on a step in the middle of the run.
    let path = file(&scratch.0, 12);
    let out = scratch.0.join("replay.json");
    let run = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["solve", path.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let replay: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let recorded: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(replay["status"], recorded["status"]);
    assert_eq!(replay["sqp_iterations"], recorded["sqp_iterations"]);
    same_rows("X", &rows_of(&replay["X"]), &rows_of(&recorded["X"]));
    same_rows("U", &rows_of(&replay["U"]), &rows_of(&recorded["U"]));
    assert!(replay["cost"].as_f64() == recorded["cost"].as_f64());
}

/// A step stopped by its time budget is recorded with the iteration at
/// which it stopped as `max_iter`: the replay reaches the same iterate and
/// says `max_iterations`.
#[test]
fn budget_capped_steps_replay_with_their_iteration_count() {
    let scratch = Scratch::new("budget");
    let log = fly_recorded(&scratch.0, SolverMode::Sqp, 5, true, |c| {
        c.sqp_time_limit = Some(std::time::Duration::from_nanos(1));
        c.sqp_max_iter = 50;
    });
    let stats = log.recorder.as_ref().unwrap();
    let capped: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::TimeLimit).map(|(i, _)| i).collect();
    assert!(!capped.is_empty(), "a 1 ns budget stops the SQP after its first iteration");
    for &k in &capped {
        assert!(stats.written.contains(&k));
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        assert_eq!(instance.status, Some(Value::from("time_limit")));
        assert_eq!(instance.settings.as_ref().unwrap().max_iter, log.steps[k].sqp_iterations);
        replay_matches(&file(&scratch.0, k), "max_iterations");
    }
}

/// Without exact replay the loop keeps its warm starts; the first step of
/// a run starts cold anyway and replays bit for bit, the later ones are
/// marked as not reproducible.
#[test]
fn warm_started_steps_are_marked_and_the_first_one_replays() {
    let scratch = Scratch::new("warm");
    let log = fly_recorded(&scratch.0, SolverMode::Sqp, 4, false, |c| c.sqp_max_iter = 1);
    let stats = log.recorder.as_ref().unwrap();
    assert_eq!(stats.written, vec![0, 1, 2, 3]);
    replay_matches(&file(&scratch.0, 0), "max_iterations");
    for k in 1..4 {
        let instance = Instance::load(&file(&scratch.0, k)).unwrap();
        assert_eq!(instance.recorded.unwrap()["reproducible"], Value::Bool(false));
    }
}

/// Converged steps are not recorded.
#[test]
fn converged_steps_write_nothing() {
    let scratch = Scratch::new("converged");
    let log = fly_recorded(&scratch.0, SolverMode::Sqp, 5, false, |_| {});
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
    let spec = BenchmarkSpec::builtin();
    let mut scenario = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    let mut config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    scenario.duration = 5.0 * config.control_period;
    let riccati = RiccatiSettings { warm_start: false, max_iter: 1, ..RiccatiSettings::realtime() };
    let record = QpRecord::Riccati((&riccati).into());
    config.recorder =
        Some(RecorderConfig { exact_replay: true, ..RecorderConfig::new(scratch.0.join("recorder"), record.clone()) });
    let solver = record.solver(config.ocp.build().unwrap(), config.sqp_settings()).unwrap();
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start()).unwrap();
    let log = fly(&config, &scenario, solver, &mut plant, |_, _| {}).unwrap();
    let failed: Vec<usize> =
        log.steps.iter().enumerate().filter(|(_, s)| s.status == StepStatus::Failed).map(|(i, _)| i).collect();
    assert!(!failed.is_empty(), "one QP iteration does not solve the QP");
    assert_eq!(log.recorder.as_ref().unwrap().written, failed);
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
