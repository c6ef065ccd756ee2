//! The sweeps: the Monte Carlo sweep is deterministic for a seed whatever
//! the threads, the wind sweep shows the estimator removing the wind's
//! offset, and both commands write what they say and refuse bad input.

use kestrel_app::sim::{EstimatorKind, PlantKind, Scenario, SolverMode};
use kestrel_app::spec::BenchmarkSpec;
use kestrel_app::sweep::{self, FlightSettings, MonteCarloPlan, Randomisation};

mod scratch;
use scratch::{Scratch, kestrel};

#[test]
fn a_monte_carlo_sweep_depends_on_its_seed_not_on_its_threads() {
    let spec = BenchmarkSpec::builtin();
    let line = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    let flight = FlightSettings::new(SolverMode::Rti, PlantKind::Rk4, EstimatorKind::None);
    let fly = |threads: usize, seed: u64| {
        let plan = MonteCarloPlan { randomisation: Randomisation::default(), runs: 4, seed };
        sweep::monte_carlo(&spec, &line, &flight, &plan, threads, || {})
    };
    let (one, two) = (fly(1, 5), fly(2, 5));
    for (a, b) in one.iter().zip(&two) {
        assert_eq!(a.draw, b.draw);
        let (a, b) = (a.outcome.as_ref().unwrap(), b.outcome.as_ref().unwrap());
        assert_eq!((a.rmse_norm_m, a.max_error_m, a.final_error_m), (b.rmse_norm_m, b.max_error_m, b.final_error_m));
    }
    // The runs differ from each other and from another seed's.
    let other = fly(2, 6);
    let rmse = |runs: &[sweep::MonteCarloRun]| -> Vec<f64> {
        runs.iter().map(|r| r.outcome.as_ref().unwrap().rmse_norm_m).collect()
    };
    assert_ne!(rmse(&one), rmse(&other));
    assert!(rmse(&one).windows(2).all(|w| w[0] != w[1]));
    // The drawn wind and model error move the vehicle off the line, but not
    // far: a 0.5 m g wind leaves at most ~0.2 m of offset.
    for run in &one {
        let s = run.outcome.as_ref().unwrap();
        assert!(run.succeeded(), "run {}: {s:?}", run.draw.index);
        assert!(
            s.final_error_m > 1e-4 && s.final_error_m < 0.25,
            "run {}: final error {}",
            run.draw.index,
            s.final_error_m
        );
    }
}

/// The line under a constant wind along x (RTI, the model as plant): with
/// the estimator the offset is gone at every fraction up to 1.5 m g, the
/// transient at 0.3 m g stays within 3 cm, and 1.9 m g is not lost; without
/// it the errors are the acados anchor's.
#[test]
fn the_wind_sweep_shows_the_estimator_removing_the_offset() {
    let spec = BenchmarkSpec::builtin();
    let fractions = [0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 1.5, 1.9];
    let winds: Vec<Scenario> =
        fractions.iter().flat_map(|&f| Scenario::builtin(&spec, "wind", Some(f)).unwrap()).collect();
    let points = sweep::wind_sweep(
        &spec,
        &winds,
        &FlightSettings::new(SolverMode::Rti, PlantKind::Rk4, EstimatorKind::Ekf),
        2,
        || {},
    );
    println!("{}", sweep::wind_table(&points));
    for p in &points {
        let (nominal, ekf) = (p.nominal.as_ref().unwrap(), p.estimated.as_ref().unwrap());
        assert!(!ekf.lost && !ekf.flipped, "{} m g with the estimator: {ekf:?}", p.fraction);
        if p.fraction <= 1.5 {
            assert!(ekf.final_error_m <= 5e-3, "{} m g: final error {} m", p.fraction, ekf.final_error_m);
        }
        if let Some((max, last)) = p.acados {
            assert!((nominal.max_error_m - max).abs() <= 1e-3 && (nominal.final_error_m - last).abs() <= 1e-3);
        }
    }
    let at = |f: f64| points.iter().find(|p| p.fraction == f).unwrap();
    assert!(at(0.3).estimated.as_ref().unwrap().max_error_m <= 0.03);
    assert!(at(1.9).nominal.as_ref().unwrap().lost, "without the estimator 1.9 m g is lost");
}

/// SQP to convergence under the strongest winds the vehicle can fly: with
/// the estimator 1.5, 1.7 and 1.9 m g are flown to within 5 mm at the end
/// and never lost; without it 1.7 and 1.9 m g are lost.
#[test]
fn sqp_with_the_estimator_flies_the_strongest_winds() {
    let spec = BenchmarkSpec::builtin();
    let winds: Vec<Scenario> =
        [1.5, 1.7, 1.9].iter().flat_map(|&f| Scenario::builtin(&spec, "wind", Some(f)).unwrap()).collect();
    let points = sweep::wind_sweep(
        &spec,
        &winds,
        &FlightSettings::new(SolverMode::Sqp, PlantKind::Rk4, EstimatorKind::Ekf),
        2,
        || {},
    );
    println!("{}", sweep::wind_table(&points));
    for p in &points {
        let (nominal, ekf) = (p.nominal.as_ref().unwrap(), p.estimated.as_ref().unwrap());
        assert!(!ekf.lost && !ekf.flipped && !ekf.diverged, "{} m g with the estimator: {ekf:?}", p.fraction);
        assert!(ekf.final_error_m <= 5e-3, "{} m g: final error {} m", p.fraction, ekf.final_error_m);
        assert_eq!(nominal.lost, p.fraction >= 1.7, "{} m g without the estimator: {nominal:?}", p.fraction);
    }
}

/// The physics plant (rotors clipped to [0, F_max], ground start) under a
/// constant wind: with the constrained OCP, whose rotor limits are exact,
/// the estimator takes the offset away (final error within 5 mm, the
/// transient at 0.3 m g within 3 cm, 1 m g not lost); with the nominal OCP,
/// whose input box is looser than the rotors, the filter reads the clipped
/// thrust as a disturbance and 1 m g is lost.
#[test]
fn the_physics_plant_needs_exact_rotor_limits_for_the_estimator() {
    let spec = BenchmarkSpec::builtin();
    let winds: Vec<Scenario> =
        [0.3, 1.0].iter().flat_map(|&f| Scenario::builtin(&spec, "wind", Some(f)).unwrap()).collect();
    let exact_limits = FlightSettings {
        constrained: true,
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, EstimatorKind::Ekf)
    };
    let exact = sweep::wind_sweep(&spec, &winds, &exact_limits, 2, || {});
    println!("{}", sweep::wind_table(&exact));
    for p in &exact {
        let ekf = p.estimated.as_ref().unwrap();
        assert!(!ekf.lost && !ekf.flipped, "{} m g with the estimator: {ekf:?}", p.fraction);
        assert!(ekf.final_error_m <= 5e-3, "{} m g: final error {} m", p.fraction, ekf.final_error_m);
    }
    assert!(exact[0].estimated.as_ref().unwrap().max_error_m <= 0.03);
    let loose =
        sweep::wind_sweep(&spec, &winds[1..], &FlightSettings { constrained: false, ..exact_limits.clone() }, 2, || {});
    assert!(loose[0].estimated.as_ref().unwrap().lost, "nominal OCP, estimator, 1 m g: {:?}", loose[0].estimated);
}

#[test]
fn the_sweep_commands_write_their_files_and_refuse_bad_input() {
    let dir = Scratch::new("files");
    let out = dir.path("mc");
    let run = kestrel(&["sweep", "line", "--runs", "3", "--seed", "2", "--no-plots", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("Success") && stdout.contains("| position error RMSE (mm) |"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "a header and one row per run:\n{csv}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["runs"], 3);
    assert_eq!(summary["seed"], 2);

    let wind = dir.path("wind");
    let run = kestrel(&["wind-sweep", "--fractions", "0.3", "--out", wind.to_str().unwrap()]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    for file in ["wind_sweep.json", "wind_sweep.md", "wind_sweep.png"] {
        assert!(wind.join(file).is_file(), "{file} missing");
    }
    assert!(String::from_utf8_lossy(&run.stdout).contains("| 0.30 |"));

    for (args, wanted) in [
        (vec!["sweep", "line", "--runs", "0"], "--runs"),
        (vec!["sweep", "line", "--mass-error", "1.5"], "mass_error"),
        (vec!["sweep", "line", "--threads", "0"], "--threads"),
        (vec!["sweep", "wind"], "draws its own wind"),
        (vec!["sweep", "nowhere"], "nowhere"),
    ] {
        let run = kestrel(&args);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(wanted), "{args:?}: {stderr}");
    }
}

/// The physics plant's effects on a plant without them are refused, by
/// both sweeps, with a message that says which flag needs which plant.
#[test]
fn plant_effects_need_the_physics_plant() {
    for args in [
        &["wind-sweep", "--plant", "rk4", "--motor-time-constant", "0.01", "--no-plots"][..],
        &["wind-sweep", "--sensor-noise", "--no-plots"][..],
        &["sweep", "line", "--runs", "1", "--sensor-noise", "--no-plots"][..],
    ] {
        let out = kestrel(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr.contains("need --plant physics"), "{args:?}: {stderr}");
    }
}

/// `--tilt-max-deg` changes the constrained OCP's tilt row for that flight
/// only; the built-in problem keeps constrained.toml's 60 degrees, and a
/// limit that is not an angle in (0, 180) degrees is refused by name.
#[test]
fn the_tilt_limit_override_is_checked_and_leaves_the_benchmark_alone() {
    use kestrel_app::benchmark::{ConstrainedOcpConfig, TiltLimitError};
    let spec = BenchmarkSpec::builtin();
    let benchmark = ConstrainedOcpConfig::from_spec(&spec).unwrap();
    assert!((benchmark.tilt_cos - 60f64.to_radians().cos()).abs() < 1e-15);
    let wide = benchmark.clone().with_tilt_max_deg(75.0).unwrap();
    assert!((wide.tilt_cos - 75f64.to_radians().cos()).abs() < 1e-15);
    assert_eq!(ConstrainedOcpConfig { tilt_cos: benchmark.tilt_cos, ..wide }, benchmark);
    for bad in [f64::NAN, 0.0, -10.0, 180.0, 200.0, f64::INFINITY] {
        let err = benchmark.clone().with_tilt_max_deg(bad).unwrap_err();
        assert!(matches!(err, TiltLimitError(v) if v.to_bits() == bad.to_bits()), "{bad}: {err}");
    }
    // A flight with the override but the nominal OCP is refused, not flown
    // with the limit silently ignored.
    let line = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    let flight = FlightSettings {
        tilt_max_deg: Some(70.0),
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Rk4, EstimatorKind::None)
    };
    assert!(sweep::fly_one(&spec, &line, &flight, None).unwrap_err().contains("constrained"));

    for (args, wanted) in [
        (&["wind-sweep", "--ocp", "constrained", "--tilt-max-deg", "NaN", "--no-plots"][..], "(0, 180)"),
        (&["wind-sweep", "--ocp", "constrained", "--tilt-max-deg", "0", "--no-plots"][..], "(0, 180)"),
        (&["wind-sweep", "--ocp", "constrained", "--tilt-max-deg", "180", "--no-plots"][..], "(0, 180)"),
        (&["wind-sweep", "--tilt-max-deg", "70", "--no-plots"][..], "--ocp constrained"),
        (&["track", "line", "--tilt-max-deg", "70", "--no-plots"][..], "--ocp constrained"),
        (&["track", "line", "--ocp", "constrained", "--tilt-max-deg=-5", "--no-plots"][..], "(0, 180)"),
    ] {
        let out = kestrel(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(wanted), "{args:?}: {stderr}");
    }
}

/// RTI with the estimator on the physics plant, constrained OCP with the
/// tilt limit `tilt_max_deg` (constrained.toml's 60 degrees with `None`).
fn tilted(tilt_max_deg: Option<f64>) -> FlightSettings {
    FlightSettings {
        constrained: true,
        tilt_max_deg,
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, EstimatorKind::Ekf)
    }
}

/// The wind rising to 1.6 and 1.7 m g after take-off (at 2 s), physics
/// plant, constrained OCP, RTI with the estimator: the steady tilt
/// atan(F / m g) is 58 and 59.5 degrees, and the transient that stops the
/// drift needs more, so constrained.toml's 60-degree limit loses the
/// vehicle at 1.6 m g where an 80-degree limit (`--tilt-max-deg 80`)
/// holds it within the loss threshold at 1.7 m g and ends on the line.
#[test]
fn a_wider_tilt_limit_holds_a_strong_wind_after_take_off() {
    use kestrel_app::sim::plant::Disturbance;
    let spec = BenchmarkSpec::builtin();
    let after_take_off = |fraction: f64| {
        let mut wind = Scenario::builtin(&spec, "wind", Some(fraction)).unwrap().remove(0);
        let Disturbance::Constant(force) = wind.disturbance else { panic!("{:?}", wind.disturbance) };
        wind.disturbance = Disturbance::From { force, start: 2.0 };
        wind
    };
    let wide = sweep::fly_one(&spec, &after_take_off(1.7), &tilted(Some(80.0)), None).unwrap();
    println!("1.7 m g, 80 deg: max {} m, final {} m", wide.max_error_m, wide.final_error_m);
    assert!(!wide.lost && !wide.flipped, "{wide:?}");
    assert!(wide.final_error_m <= 5e-3, "final error {} m", wide.final_error_m);
    let benchmark = sweep::fly_one(&spec, &after_take_off(1.6), &tilted(None), None).unwrap();
    println!("1.6 m g, 60 deg: max {} m, final {} m", benchmark.max_error_m, benchmark.final_error_m);
    assert!(benchmark.lost, "{benchmark:?}");
}

/// From the ground (the wind from t = 0) at 1.5 m g, physics plant,
/// constrained OCP, RTI with the estimator: the 60-degree limit loses the
/// vehicle, an 80-degree one holds it. The filter holds the contact's
/// forces and learns its torques while the vehicle is dragged along the
/// ground; learning every contact force, it crashed here.
#[test]
fn a_wider_tilt_limit_holds_1_5_mg_from_the_ground() {
    let spec = BenchmarkSpec::builtin();
    let wind = Scenario::builtin(&spec, "wind", Some(1.5)).unwrap().remove(0);
    let wide = sweep::fly_one(&spec, &wind, &tilted(Some(80.0)), None).unwrap();
    println!("1.5 m g from the ground, 80 deg: max {} m, final {} m", wide.max_error_m, wide.final_error_m);
    assert!(!wide.lost && !wide.flipped, "{wide:?}");
    assert!(wide.final_error_m <= 5e-3, "final error {} m", wide.final_error_m);
    let benchmark = sweep::fly_one(&spec, &wind, &tilted(None), None).unwrap();
    println!("1.5 m g from the ground, 60 deg: max {} m", benchmark.max_error_m);
    assert!(benchmark.lost && !benchmark.flipped, "{benchmark:?}");
}

/// The references the closed loop gives the OCP under an estimated force
/// `f`: the hover that balances it, thrust `|m g e3 − f|` along the tilted
/// body z axis, composed with the trajectory's yaw; with no force exactly
/// the nominal hover thrust and attitude.
#[test]
fn the_estimated_force_gives_the_hover_that_balances_it() {
    use kestrel::nalgebra::{Vector3, Vector4};
    use kestrel_app::benchmark::{disturbed_hover, tilt_then};
    let (m, g) = (0.027, 9.81);
    let yaw = Vector4::new(0.3f64.cos(), 0.0, 0.0, 0.3f64.sin());
    let (thrust, tilt) = disturbed_hover(m, g, &Vector3::zeros()).unwrap();
    assert_eq!((thrust, tilt), (m * g, Vector4::new(1.0, 0.0, 0.0, 0.0)));
    assert_eq!(tilt_then(&tilt, &yaw), yaw);
    let body_z = |q: &Vector4<f64>| {
        let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
        Vector3::new(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))
    };
    for f in [Vector3::new(1.8 * m * g, 0.0, 0.0), Vector3::new(-0.1, 0.2, 0.05), Vector3::new(0.0, 0.0, -0.1)] {
        let (thrust, tilt) = disturbed_hover(m, g, &f).unwrap();
        let q = tilt_then(&tilt, &yaw);
        assert!((q.norm() - 1.0).abs() < 1e-12, "{q:?}");
        // Thrust along the body z axis plus the force balances the weight.
        let balance = body_z(&q) * thrust + f - Vector3::new(0.0, 0.0, m * g);
        assert!(balance.norm() < 1e-12, "f = {f:?}: {balance:?}");
    }
    // No upright hover holds a force that lifts more than the weight.
    assert_eq!(disturbed_hover(m, g, &Vector3::new(0.0, 0.0, 2.0 * m * g)), None);
}
