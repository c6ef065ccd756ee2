//! Fault injection in the closed loop: NaN, stale and dropped periods on
//! the line (counted by kind, the documented fallback applied, the vehicle
//! not lost), a rotor fault on the physics plant (reported, no panic), and
//! the `[faults]` keys' validation.

use std::path::Path;

use kestrel_app::report::Summary;
use kestrel_app::sim::faults::{DEFAULT_HOVER_AFTER, Fallback, FaultKind};
use kestrel_app::sim::scenario::{ScenarioError, ScenarioFile};
use kestrel_app::sim::{ClosedLoopConfig, RunLog, StepStatus, build_scenario_plant, fly};

fn fly_text(text: &str) -> (RunLog, Summary) {
    let file = ScenarioFile::parse(text, "test.toml", None).unwrap();
    let sc = &file.scenarios[0];
    let mut config = ClosedLoopConfig::from_spec(&file.spec, file.solver.unwrap_or(kestrel_app::sim::SolverMode::Rti));
    config.estimator = sc.estimator.unwrap_or_default();
    let solver = config.riccati_solver().unwrap();
    let mut plant = build_scenario_plant(sc, &file.spec.vehicle, &config).unwrap();
    let log = fly(&config, sc, solver, plant.as_mut(), |_, _| {}).unwrap();
    let summary = Summary::of(&log);
    (log, summary)
}

fn scenario_file(name: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)).unwrap()
}

/// `scenarios/line_faults.toml`: the counts equal the injected faults, each
/// faulty period falls back (the last plan, then hover after 10 periods of
/// the 15-period outage), the hover periods apply exactly the hover input,
/// and the vehicle is not lost.
#[test]
fn measurement_faults_are_counted_and_flown_through() {
    let text = scenario_file("line_faults.toml");
    let file = ScenarioFile::parse(&text, "line_faults.toml", None).unwrap();
    let plan = file.scenarios[0].faults.clone().unwrap();
    let (log, summary) = fly_text(&text);
    let faults = summary.faults.as_ref().expect("the run reports its faults");
    assert_eq!(faults.nan_measurement, plan.nan_measurement_at.len());
    assert_eq!(faults.stale_measurement, plan.stale_at.len());
    assert_eq!(faults.dropped_period, plan.dropped_period_at.len());
    assert_eq!(faults.solver_failures, 0);
    let injected = plan.nan_measurement_at.len() + plan.stale_at.len() + plan.dropped_period_at.len();
    assert_eq!(summary.failed_steps, injected, "every faulty period is a failed step");
    // The longest outage: dropped periods 3.00 .. 3.14 s, 15 in a row.
    assert_eq!(plan.hover_after, DEFAULT_HOVER_AFTER);
    assert_eq!(faults.fallback_hover, 15 - DEFAULT_HOVER_AFTER);
    assert_eq!(faults.fallback_last_plan, injected - faults.fallback_hover);
    let hover = ClosedLoopConfig::from_spec(&file.spec, log.mode).ocp.hover_input();
    for (i, step) in log.steps.iter().enumerate() {
        assert_eq!(step.fault.is_some(), step.status == StepStatus::Failed, "step {i}");
        assert_eq!(step.fault.is_some(), step.fallback.is_some(), "step {i}");
        if step.fallback == Some(Fallback::Hover) {
            assert_eq!(step.u.as_slice(), &hover, "step {i} hovers");
        }
        if step.fallback == Some(Fallback::LastPlan) {
            assert!(step.u.iter().all(|v| v.is_finite()));
        }
    }
    // The first hover period is the 11th of the outage that starts at 3.00 s.
    let first_hover = log.steps.iter().position(|s| s.fallback == Some(Fallback::Hover)).unwrap();
    assert_eq!(first_hover, 300 + DEFAULT_HOVER_AFTER);
    assert_eq!(log.steps[300].fault, Some(FaultKind::DroppedPeriod));
    assert!(log.errors.iter().any(|(i, e)| *i == 50 && e.contains("x0")), "the NaN's typed error is kept");
    assert!(!summary.lost && !summary.diverged, "max error {} m", summary.max_error_m);
    assert!(summary.max_error_m < 0.05, "max error {} m", summary.max_error_m);
}

/// One rotor at 40 % from 1 s on the physics plant: the run ends (no
/// panic), the report says whether and when the vehicle was lost and how
/// far off it got after the fault; a rotor at 100 % changes nothing.
#[test]
fn rotor_fault_is_reported() {
    let base = "trajectory = \"line\"\nplant = \"physics\"\n";
    let (log, summary) = fly_text(&format!("{base}[faults.rotor]\nrotor = 1\nfraction = 0.4\nfrom = 1.0\n"));
    let rotor = summary.faults.as_ref().and_then(|f| f.rotor).expect("the rotor fault's outcome");
    assert_eq!((rotor.fault.rotor, rotor.fault.fraction, rotor.fault.from), (1, 0.4, 1.0));
    assert_eq!(rotor.lost, rotor.t_lost_s.is_some() || rotor.diverged);
    assert!(rotor.t_lost_s.is_none_or(|t| t >= 1.0));
    println!(
        "rotor 1 at 40 % from 1 s: lost {} (at {:?} s), max error after the fault {:.3} m, diverged {}",
        rotor.lost, rotor.t_lost_s, rotor.max_error_after_m, rotor.diverged
    );
    assert!(rotor.max_error_after_m.is_finite());
    assert!(!log.steps.is_empty());

    let (_, healthy) = fly_text(&format!("{base}[faults.rotor]\nrotor = 1\nfraction = 1.0\nfrom = 1.0\n"));
    let healthy_rotor = healthy.faults.as_ref().and_then(|f| f.rotor).unwrap();
    assert!(!healthy_rotor.lost, "a rotor at full thrust is no fault");
    assert!(healthy_rotor.max_error_after_m < rotor.max_error_after_m);
}

fn parse_error(faults: &str) -> ScenarioError {
    let text = format!("trajectory = \"line\"\n{faults}");
    ScenarioFile::parse(&text, "bad.toml", None).expect_err(faults)
}

/// Wrong `[faults]` entries are errors that name the key.
#[test]
fn bad_fault_keys_are_named() {
    let cases = [
        ("[faults]\nnan_at = [1.0]\n", "nan_at"),
        ("[faults]\nstale_at = [-1.0]\n", "faults.stale_at"),
        ("[faults]\nstale_at = [0.0]\n", "faults.stale_at"),
        ("[faults]\ndropped_period_at = [99.0]\n", "faults.dropped_period_at"),
        ("[faults]\nnan_measurement_at = [1.0]\ndropped_period_at = [1.001]\n", "faults.dropped_period_at"),
        ("[faults]\nhover_after = -1\n", "faults.hover_after"),
        ("[faults.rotor]\nrotor = 1\nfraction = 0.5\nfrom = 1.0\n", "faults.rotor"),
        ("plant = \"physics\"\n[faults.rotor]\nrotor = 5\nfraction = 0.5\nfrom = 1.0\n", "faults.rotor.rotor"),
        ("plant = \"physics\"\n[faults.rotor]\nrotor = 1\nfraction = 1.5\nfrom = 1.0\n", "faults.rotor.fraction"),
        ("[recorder]\ncaps = 3\n", "caps"),
        ("[faults.random]\nrate = 1.5\n", "faults.random.rate"),
        ("[faults.random]\nrate = 0.1\nkinds = [\"spark\"]\n", "faults.random.kinds"),
        ("[faults.random]\nrate = 0.1\nkinds = [\"stale\", \"stale\"]\n", "faults.random.kinds"),
        ("[faults.random]\nrate = 0.1\nkinds = []\n", "faults.random.kinds"),
        ("[physics]\nmotor_time_constant = 0.01\n", "physics"),
        ("plant = \"physics\"\n[physics]\nmotor_time_constant = -0.01\n", "physics.motor_time_constant"),
        ("plant = \"physics\"\n[physics]\nsensor_noise = [1.0, 1.0, -1.0, 1.0]\n", "physics.sensor_noise"),
        ("plant = \"physics\"\n[physics]\nrotor_efficiency = [0.8, 1.0, 1.0, nan]\n", "physics.rotor_efficiency"),
        ("plant = \"physics\"\n[physics]\nfriction = -1.0\n", "physics.friction"),
        ("plant = \"physics\"\n[physics]\nlag = 0.01\n", "lag"),
    ];
    for (faults, key) in cases {
        let e = parse_error(faults);
        let message = e.to_string();
        assert!(message.contains(key), "{faults:?}: {message}");
        assert!(e.key().is_some_and(|k| k.contains(key)), "{faults:?}: key {:?}", e.key());
    }
}

/// `scenarios/line_random_faults.toml`: the random faults are a function of
/// the seed (the same seed gives the same periods, another seed others),
/// the run counts exactly the scheduled ones, flies through them and is
/// not lost; rate 0 injects nothing.
#[test]
fn random_faults_are_seeded_counted_and_flown_through() {
    let text = scenario_file("line_random_faults.toml");
    let file = ScenarioFile::parse(&text, "line_random_faults.toml", None).unwrap();
    let sc = &file.scenarios[0];
    let plan = sc.faults.clone().unwrap();
    let dt = file.spec.closed_loop.control_period;
    let steps = (sc.duration / dt).round() as usize;
    let schedule = plan.schedule(dt, steps).unwrap();
    assert_eq!(schedule, plan.schedule(dt, steps).unwrap(), "same seed, same faults");
    let mut other = plan.clone();
    other.random.as_mut().unwrap().seed += 1;
    assert_ne!(schedule, other.schedule(dt, steps).unwrap(), "another seed, other faults");
    assert_eq!(schedule[0], None, "the first measurement is never faulted");
    let count = |kind: FaultKind| schedule.iter().filter(|f| **f == Some(kind)).count();
    let total = schedule.iter().flatten().count();
    let rate = plan.random.as_ref().unwrap().rate;
    // 3 % of the periods, within a generous binomial band.
    let expected = rate * (steps - 1) as f64;
    assert!((total as f64 - expected).abs() < 4.0 * expected.sqrt() + 1.0, "{total} faults, expected ~{expected}");
    for kind in [FaultKind::NanMeasurement, FaultKind::StaleMeasurement, FaultKind::DroppedPeriod] {
        assert!(count(kind) > 0, "{kind:?} drawn");
    }

    let (log, summary) = fly_text(&text);
    let faults = summary.faults.as_ref().expect("the run reports its faults");
    assert_eq!(faults.nan_measurement, count(FaultKind::NanMeasurement));
    assert_eq!(faults.stale_measurement, count(FaultKind::StaleMeasurement));
    assert_eq!(faults.dropped_period, count(FaultKind::DroppedPeriod));
    assert_eq!(faults.solver_failures, 0);
    for (i, (step, fault)) in log.steps.iter().zip(&schedule).enumerate() {
        assert_eq!(step.fault, *fault, "step {i}");
    }
    println!(
        "random faults: {total} in {steps} periods ({} NaN, {} stale, {} dropped); max error {:.4} m, RMSE {:.4} m",
        faults.nan_measurement,
        faults.stale_measurement,
        faults.dropped_period,
        summary.max_error_m,
        summary.rmse_norm_m
    );
    assert!(!summary.lost && !summary.diverged, "max error {} m", summary.max_error_m);
    assert!(summary.max_error_m < 0.05, "max error {} m", summary.max_error_m);

    let none = ScenarioFile::parse(&text.replace("rate = 0.03", "rate = 0.0"), "t.toml", None).unwrap();
    let plan = none.scenarios[0].faults.clone().unwrap();
    assert!(!plan.has_measurement_faults());
    assert!(plan.schedule(dt, steps).unwrap().iter().all(Option::is_none));
}

/// `scenarios/weak_rotor.toml`: its `[physics]` reaches the plant (rotor 1
/// at 80 %, motor lag, sensor noise): the estimator brings the line's final
/// error under 1 cm, the same file without the estimator ends further off,
/// and all rotors at 100 % is a different flight.
#[test]
fn physics_keys_reach_the_plant() {
    let text = scenario_file("weak_rotor.toml");
    let file = ScenarioFile::parse(&text, "weak_rotor.toml", None).unwrap();
    let physics = &file.scenarios[0].physics;
    assert_eq!(physics.rotor_efficiency, [0.8, 1.0, 1.0, 1.0]);
    assert_eq!(physics.motor_time_constant, Some(0.01));
    assert_eq!(physics.sensor_noise, Some([1e-3, 1e-2, 1e-3, 1e-2]));
    assert_eq!(physics.noise_seed, 7);
    let (_, with) = fly_text(&text);
    let (_, without) = fly_text(&text.replace("estimator = \"ekf\"", "estimator = \"none\""));
    println!(
        "weak rotor, physics plant: final error {:.4} m with the estimator, {:.4} m without",
        with.final_error_m, without.final_error_m
    );
    assert!(!with.lost && !with.flipped, "with the estimator");
    assert!(with.final_error_m <= 0.01, "final error {} m with the estimator", with.final_error_m);
    assert!(without.final_error_m > 2.0 * with.final_error_m.max(1e-3), "the weak rotor is felt without the estimator");
    let (_, healthy) = fly_text(&text.replace("[0.8, 1.0, 1.0, 1.0]", "[1.0, 1.0, 1.0, 1.0]"));
    assert_ne!(healthy.final_error_m, with.final_error_m);
}
