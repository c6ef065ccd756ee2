//! The reference governor ([`kestrel_app::sim::governor`]) and the
//! per-step compute budget:
//!
//! - the infeasible fast circle, governed: no flip, within 0.1 m of the path
//!   (nearest point of the whole curve) at every instant, the governed clock
//!   reaches the end of the scenario, the vehicle ends at the hover point;
//!   RTI and SQP on `rk4`, nominal and constrained OCP, and on `physics`;
//! - on the feasible scenarios (line, circle, lemniscate; RTI and SQP) the
//!   governor never engages: rate 1 at every instant and the very same
//!   run as without it;
//! - an SQP out of iterations or of time flies its iterate, and the report
//!   counts those steps;
//! - the scenario-file keys `ocp`, `hessian`, `governor`, `sqp_max_iter`,
//!   `sqp_budget_ms`, and `kestrel track --governor`.

use std::time::Duration;

use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{HessianApproximation, SqpSettings};
use kestrel_app::benchmark::ConstrainedOcpConfig;
use kestrel_app::models::quadrotor;
use kestrel_app::report::Summary;
use kestrel_app::sim::governor::GovernorSettings;
use kestrel_app::sim::scenario::{OcpVariant, PlantKind, Scenario, ScenarioFile};
use kestrel_app::sim::{ClosedLoopConfig, RunLog, SolverMode, StepStatus, build_plant, fly};
use kestrel_app::spec::BenchmarkSpec;

mod scratch;
use scratch::{Scratch, kestrel};

/// Flies a built-in scenario as `kestrel track` does (Riccati engine with
/// its real-time tolerances, adaptive Hessian).
fn run(name: &str, mode: SolverMode, plant: PlantKind, constrained: bool, governor: bool) -> RunLog {
    let spec = BenchmarkSpec::builtin();
    let mut sc = Scenario::builtin(&spec, name, None).unwrap().remove(0);
    sc.plant = plant;
    let mut config = ClosedLoopConfig::from_spec(&spec, mode);
    config.governor = governor.then(GovernorSettings::default);
    if constrained {
        config.constrained =
            Some(ConstrainedOcpConfig { base: config.ocp.clone(), ..ConstrainedOcpConfig::from_spec(&spec).unwrap() });
    }
    let ocp = match &config.constrained {
        None => config.ocp.build(),
        Some(c) => c.build(),
    }
    .unwrap();
    let settings = SqpSettings { hessian: HessianApproximation::Adaptive, ..config.sqp_settings() };
    let solver = quadrotor::Solver::with_riccati_settings(ocp, settings, RiccatiSettings::realtime()).unwrap();
    let mut plant = build_plant(plant, &spec.vehicle, &config, &sc.trajectory.start()).unwrap();
    fly(&config, &sc, solver, plant.as_mut(), |_, _| {}).unwrap()
}

/// The goals on the governed infeasible circle.
fn check_governed_infeasible(mode: SolverMode, plant: PlantKind, constrained: bool) {
    let log = run("infeasible", mode, plant, constrained, true);
    let s = Summary::of(&log);
    let g = s.governor.expect("a governed run");
    println!(
        "infeasible {mode} {} {}: path distance max {:.1} mm, RMSE {:.1} mm; time stretch {:.3}, slowest rate {:.3}, \
         clock {:.2} of {:.2} s, final error {:.2e} m, max tilt {:.1} deg",
        plant.name(),
        if constrained { "constrained" } else { "nominal" },
        s.path_distance_m.max * 1e3,
        s.path_distance_m.rmse * 1e3,
        g.time_stretch,
        g.min_rate,
        g.final_clock_s,
        g.nominal_duration_s,
        s.final_error_m,
        s.max_tilt_deg
    );
    assert!(!s.flipped && !s.diverged, "flipped {} diverged {}", s.flipped, s.diverged);
    assert_eq!(log.path_distance.len(), log.samples.len());
    let worst = log.path_distance.iter().copied().fold(0.0, f64::max);
    assert!(worst <= 0.1, "{worst} m from the path");
    assert!(log.path_distance.iter().all(|d| d.is_finite()));
    // The whole path was flown: the clock got to the end of the scenario.
    assert!(g.completed && g.final_clock_s >= g.nominal_duration_s - 0.5 * log.control_period, "{g:?}");
    // ... later than the nominal clock: the governor did slow it.
    assert!(g.time_stretch > 1.05 && g.min_rate < 0.9, "{g:?}");
    // The clock never runs backwards, nor faster than real time.
    let settings = log.governor.unwrap().settings;
    for w in log.samples.windows(2) {
        assert!(w[1].s >= w[0].s && w[1].s - w[0].s <= w[1].t - w[0].t + 1e-12);
        assert!((settings.rate_min..=1.0).contains(&w[1].s_rate));
    }
    // Back at the hover point, and not lost on the way.
    assert!(s.final_error_m < 0.01, "final error {} m", s.final_error_m);
    assert!(!s.lost && s.trackable, "lost at {:?} s", s.t_lost_s);
}

#[test]
fn governed_infeasible_circle_rti_rk4() {
    check_governed_infeasible(SolverMode::Rti, PlantKind::Rk4, false);
}

#[test]
fn governed_infeasible_circle_sqp_rk4() {
    check_governed_infeasible(SolverMode::Sqp, PlantKind::Rk4, false);
}

#[test]
fn governed_infeasible_circle_rti_rk4_constrained() {
    check_governed_infeasible(SolverMode::Rti, PlantKind::Rk4, true);
}

#[test]
fn governed_infeasible_circle_rti_physics() {
    check_governed_infeasible(SolverMode::Rti, PlantKind::Physics, false);
}

#[test]
fn governed_infeasible_circle_sqp_physics_constrained() {
    check_governed_infeasible(SolverMode::Sqp, PlantKind::Physics, true);
}

/// Without the governor the same run cuts the path (the contrast the
/// governor is for).
#[test]
fn ungoverned_infeasible_circle_leaves_the_path() {
    let s = Summary::of(&run("infeasible", SolverMode::Rti, PlantKind::Rk4, true, false));
    assert!(s.governor.is_none());
    assert!(s.path_distance_m.max > 0.1 && s.lost, "{:?}", s.path_distance_m);
}

/// On every feasible scenario the governor never engages: rate 1 and clock
/// = time at every instant, and the run is the one without it to the bit.
#[test]
fn governor_never_engages_on_feasible_scenarios() {
    for name in ["line", "circle", "lemniscate"] {
        for mode in [SolverMode::Rti, SolverMode::Sqp] {
            let on = run(name, mode, PlantKind::Rk4, false, true);
            let off = run(name, mode, PlantKind::Rk4, false, false);
            assert!(on.samples.iter().all(|s| s.s_rate == 1.0 && s.s == s.t), "{name} {mode}: the governor engaged");
            assert_eq!(on.samples.len(), off.samples.len(), "{name} {mode}");
            let (a, b) = (Summary::of(&on), Summary::of(&off));
            assert_eq!(a.rmse_m, b.rmse_m, "{name} {mode}");
            assert_eq!(a.max_error_m, b.max_error_m, "{name} {mode}");
            assert_eq!(a.path_distance_m, b.path_distance_m, "{name} {mode}");
            let g = a.governor.unwrap();
            assert!(g.completed && g.time_stretch == 1.0 && g.slowed_samples == 0, "{name} {mode}: {g:?}");
            // On a feasible path the vehicle is near the path anyway.
            assert!(a.path_distance_m.max < 0.01 && a.path_distance_m.max <= a.max_error_m + 1e-12);
        }
    }
}

/// A tiny compute budget: each SQP flies its iterate when out of time or
/// iterations, the report counts those steps and the run goes on.
#[test]
fn sqp_out_of_budget_flies_its_iterate_and_is_counted() {
    let spec = BenchmarkSpec::builtin();
    let sc = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    let fly_with = |config: ClosedLoopConfig| {
        let log = kestrel_app::sim::fly_rk4(&config, &sc, |_, _| {}).unwrap();
        (Summary::of(&log), log)
    };
    let base = ClosedLoopConfig::from_spec(&spec, SolverMode::Sqp);
    let (full, _) = fly_with(base.clone());
    assert_eq!((full.max_iteration_steps, full.time_limit_steps, full.failed_steps), (0, 0, 0));

    let (s, log) = fly_with(ClosedLoopConfig { sqp_max_iter: 1, ..base.clone() });
    let capped = log.steps.iter().filter(|st| st.status == StepStatus::MaxIterations).count();
    assert!(capped > 0 && s.max_iteration_steps == capped && s.failed_steps == 0, "{capped} {s:?}");
    assert!(log.steps.iter().all(|st| st.sqp_iterations <= 1));
    assert!(!s.lost && s.max_error_m < 0.05, "one iteration per step still tracks: {}", s.max_error_m);

    // 1 ns: every SQP that needs an iteration spends its budget in its first one.
    let (s, log) = fly_with(ClosedLoopConfig { sqp_time_limit: Some(Duration::from_nanos(1)), ..base });
    let timed_out = log.steps.iter().filter(|st| st.status == StepStatus::TimeLimit).count();
    assert!(timed_out > 0 && s.time_limit_steps == timed_out && s.failed_steps == 0, "{timed_out} {s:?}");
    assert!(log.steps.iter().filter(|st| st.status == StepStatus::TimeLimit).all(|st| st.sqp_iterations == 1));
    assert_eq!(timed_out + s.max_iteration_steps + count(&log, StepStatus::Converged), log.steps.len());
    assert!(!s.lost && s.max_error_m < 0.05, "{}", s.max_error_m);
}

fn count(log: &RunLog, status: StepStatus) -> usize {
    log.steps.iter().filter(|st| st.status == status).count()
}

#[test]
fn scenario_keys_for_the_controller_and_their_errors() {
    let parse = |text: &str| ScenarioFile::parse(text, "test.toml", None);
    let err = |text: &str| parse(text).unwrap_err().to_string();
    let e = err("trajectory = \"line\"\nocp = \"tight\"\n");
    assert!(e.contains("`ocp`") && e.contains("tight") && e.contains("constrained"), "{e}");
    let e = err("trajectory = \"line\"\nhessian = \"newton\"\n");
    assert!(e.contains("`hessian`") && e.contains("gauss-newton"), "{e}");
    let e = err("trajectory = \"line\"\ngovernor = \"yes\"\n");
    assert!(e.contains("`governor`") && e.contains("on, off"), "{e}");
    let e = err("trajectory = \"line\"\ngovernor = true\n");
    assert!(e.contains("governor"), "{e}");
    let e = err("trajectory = \"line\"\nsqp_max_iter = 0\n");
    assert!(e.contains("`sqp_max_iter`") && e.contains("at least 1"), "{e}");
    let e = err("trajectory = \"line\"\nsqp_budget_ms = -2.0\n");
    assert!(e.contains("`sqp_budget_ms`") && e.contains("milliseconds"), "{e}");

    let e = err("trajectory = \"line\"\nstage_steps = \"2x0.01,0x0.05\"\n");
    assert!(e.contains("`stage_steps`") && e.contains("`0x0.05` is not an interval length"), "{e}");
    let e = err("trajectory = \"line\"\nstage_steps = \"0.01,-0.05\"\n");
    assert!(e.contains("`stage_steps`") && e.contains("`-0.05`"), "{e}");
    let e = err("trajectory = \"line\"\nlevenberg_marquardt = -0.1\n");
    assert!(e.contains("`levenberg_marquardt`") && e.contains(">= 0"), "{e}");
    let e = err("trajectory = \"line\"\nestimator_gate = 0.0\n");
    assert!(e.contains("`estimator_gate`") && e.contains("positive threshold"), "{e}");
    let e = err("trajectory = \"line\"\ntilt_max_deg = 190.0\n");
    assert!(e.contains("`tilt_max_deg`") && e.contains("190"), "{e}");

    let ok = parse(
        "trajectory = \"infeasible\"\nocp = \"constrained\"\nhessian = \"exact\"\ngovernor = \"on\"\nsqp_max_iter = 7\nsqp_budget_ms = 2.5\nstage_steps = \"2x0.01, 0.03\"\nlevenberg_marquardt = 0.5\ntilt_max_deg = 75.0\nestimator_gate = 80.0\n",
    )
    .unwrap();
    let settings = ok.scenarios[0].settings.clone();
    assert_eq!(settings.stage_steps, Some(vec![0.01, 0.01, 0.03]));
    assert_eq!(settings.levenberg_marquardt, Some(0.5));
    assert_eq!(settings.tilt_max_deg, Some(75.0));
    assert_eq!(settings.estimator_gate, Some(80.0));
    assert_eq!(settings.ocp, Some(OcpVariant::Constrained));
    assert_eq!(settings.hessian, Some(HessianApproximation::Exact));
    assert_eq!(settings.governor, Some(true));
    assert_eq!(settings.sqp_max_iter, Some(7));
    assert_eq!(settings.sqp_budget, Some(Duration::from_micros(2500)));
    let none = parse("trajectory = \"line\"\n").unwrap().scenarios[0].settings.clone();
    assert_eq!(none, Default::default());
}

/// `track --governor on` on the infeasible circle: the governor table, its
/// plot, the summary's fields; a scenario file's `governor = "on"` loses
/// to `--governor off`; bad values name the flag.
#[test]
fn track_governor_flag_and_scenario_key() {
    let scratch = Scratch::new("track");
    let out = scratch.0.join("run");
    let json = scratch.0.join("summary.json");
    let o = kestrel(&[
        "track",
        "infeasible",
        "--ocp",
        "constrained",
        "--governor",
        "on",
        "--out",
        out.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("Reference governor") && stdout.contains("time stretch"), "{stdout}");
    assert!(out.join("governor.png").is_file());
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(summary["governor"]["completed"], true);
    assert!(summary["governor"]["time_stretch"].as_f64().unwrap() > 1.0);
    assert!(summary["path_distance_m"]["max"].as_f64().unwrap() <= 0.1);

    // The file asks for the governor (and the constrained OCP); the command line turns it off.
    let file = scratch.0.join("governed.toml");
    std::fs::write(&file, "trajectory = \"line\"\nocp = \"constrained\"\ngovernor = \"on\"\n").unwrap();
    let json2 = scratch.0.join("line.json");
    let o = kestrel(&[
        "track",
        file.to_str().unwrap(),
        "--governor",
        "off",
        "--no-plots",
        "--out",
        scratch.0.join("line").to_str().unwrap(),
        "--json",
        json2.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json2).unwrap()).unwrap();
    assert!(summary.get("governor").is_none(), "--governor off wins over the file");
    assert!(summary.get("constraints").is_some(), "the file's ocp = \"constrained\" applies");

    let o = kestrel(&["track", "line", "--governor", "maybe"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--governor"));
    let o = kestrel(&["track", "line", "--max-iter", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--max-iter"));
}
