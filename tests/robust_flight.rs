//! Flight when the world is not the model, with and without the
//! disturbance estimator (which estimates a force and a torque, not mass or
//! inertia):
//! - model error unknown to the controller (payload, inertia) on the line
//!   and the circle, on the model as plant and on the physics plant (one run
//!   with motor lag and sensor noise): with the estimator nothing is lost or
//!   flipped and the final error is within 1 cm;
//! - gusts on the circle: with the estimator the RMSE is at most half of
//!   what it is without;
//! - no disturbance: the estimator leaves the RMSE within 5 % (on the
//!   physics plant's lemniscate within 20 %, see the test);
//! - the plant's true force fed to the OCP (a perfect estimator) bounds
//!   what the filter gives;
//! - a push of 1.8 m g after take-off on the physics plant: SQP on the
//!   benchmark's 50 ms grid loses the vehicle, on a grid with two 10 ms
//!   intervals first it holds it within 0.5 m; with sensor noise the
//!   estimator's innovation gate is what holds it.
//!
//! Every table is printed (`-- --nocapture`).

use kestrel_app::report::Summary;
use kestrel_app::sim::{EstimatorKind, PhysicsSettings, PlantKind, Scenario, SolverMode, scenario};
use kestrel_app::spec::BenchmarkSpec;
use kestrel_app::sweep::{Draw, FlightSettings, MonteCarloPlan, Randomisation, fly_one, monte_carlo};

/// A draw with only the model error: no wind, no offset.
fn model_error(mass_factor: f64, inertia_factors: [f64; 3]) -> Draw {
    Draw {
        index: 0,
        wind_fraction: 0.0,
        wind_azimuth_deg: 0.0,
        mass_factor,
        inertia_factors,
        initial_offset_m: [0.0; 3],
        noise_seed: 1,
    }
}

/// The physics plant with a 10 ms motor lag and the sensor noise of
/// `kestrel sweep --sensor-noise` (1 mm, 1 cm/s, 1 mrad, 10 mrad/s).
fn lag_and_noise() -> PhysicsSettings {
    PhysicsSettings {
        motor_time_constant: Some(0.01),
        sensor_noise: Some([1e-3, 1e-2, 1e-3, 1e-2]),
        ..PhysicsSettings::default()
    }
}

fn builtin(spec: &BenchmarkSpec, name: &str) -> Scenario {
    Scenario::builtin(spec, name, None).unwrap().remove(0)
}

fn flight(mode: SolverMode, plant: PlantKind, estimator: EstimatorKind, physics: &PhysicsSettings) -> FlightSettings {
    FlightSettings { physics: physics.clone(), ..FlightSettings::new(mode, plant, estimator) }
}

/// Flies `scenario` without and with the estimator.
fn off_and_on(
    spec: &BenchmarkSpec,
    scenario: &Scenario,
    (mode, plant, physics): (SolverMode, PlantKind, &PhysicsSettings),
    draw: Option<&Draw>,
) -> (Summary, Summary) {
    let fly = |estimator| fly_one(spec, scenario, &flight(mode, plant, estimator, physics), draw).unwrap();
    (fly(EstimatorKind::None), fly(EstimatorKind::Ekf))
}

#[test]
fn the_estimator_absorbs_mass_and_inertia_error() {
    let spec = BenchmarkSpec::builtin();
    let ideal = PhysicsSettings::default();
    let lagged = lag_and_noise();
    let cases = [
        ("payload +30 % mass", model_error(1.3, [1.0; 3])),
        ("inertia +30 %", model_error(1.0, [1.3; 3])),
        ("inertia -30 %", model_error(1.0, [0.7; 3])),
    ];
    println!("| model error | scenario | plant | max e off / on (m) | final e off / on (m) | lost off / on |");
    println!("|---|---|---|---|---|---|");
    let mut failures = Vec::new();
    for (what, error) in &cases {
        for name in ["line", "circle"] {
            let runs = [
                ("rk4", PlantKind::Rk4, &ideal),
                ("physics", PlantKind::Physics, &ideal),
                ("physics, motor lag and noise", PlantKind::Physics, &lagged),
            ];
            // One lag-and-noise run per case is enough to show the effects together.
            let runs = if name == "line" { &runs[..] } else { &runs[..2] };
            for &(plant_name, plant, physics) in runs {
                let (off, on) =
                    off_and_on(&spec, &builtin(&spec, name), (SolverMode::Rti, plant, physics), Some(error));
                println!(
                    "| {what} | {name} | {plant_name} | {:.4} / {:.4} | {:.4} / {:.4} | {} / {} |",
                    off.max_error_m,
                    on.max_error_m,
                    off.final_error_m,
                    on.final_error_m,
                    off.lost || off.flipped,
                    on.lost || on.flipped,
                );
                if on.lost || on.flipped || on.final_error_m > 0.01 {
                    failures.push(format!("{what}, {name}, {plant_name}: {on:?}"));
                }
            }
        }
    }
    // The payload leaves the nominal controller an offset that the estimator removes.
    let (off, on) =
        off_and_on(&spec, &builtin(&spec, "line"), (SolverMode::Rti, PlantKind::Rk4, &ideal), Some(&cases[0].1));
    assert!(off.final_error_m > 0.02 && on.final_error_m < 1e-3, "{} {}", off.final_error_m, on.final_error_m);
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A rotor that gives 20 % less thrust than commanded (physics plant): the
/// controller's mixer is wrong, which the estimator sees as a force and a
/// torque.
#[test]
fn the_estimator_absorbs_a_weak_rotor() {
    let spec = BenchmarkSpec::builtin();
    let weak = PhysicsSettings { rotor_efficiency: [0.8, 1.0, 1.0, 1.0], ..PhysicsSettings::default() };
    for name in ["line", "circle"] {
        let (off, on) = off_and_on(&spec, &builtin(&spec, name), (SolverMode::Rti, PlantKind::Physics, &weak), None);
        println!(
            "weak rotor, {name}: max e {:.4} / {:.4} m, final e {:.4} / {:.4} m, lost {} / {} (without / with the estimator)",
            off.max_error_m,
            on.max_error_m,
            off.final_error_m,
            on.final_error_m,
            off.lost || off.flipped,
            on.lost || on.flipped
        );
        assert!(!on.lost && !on.flipped && on.final_error_m <= 0.01, "{name}: {on:?}");
    }
    let bad = PhysicsSettings { rotor_efficiency: [f64::NAN, 1.0, 1.0, 1.0], ..PhysicsSettings::default() };
    let line = builtin(&spec, "line");
    let error = fly_one(&spec, &line, &flight(SolverMode::Rti, PlantKind::Physics, EstimatorKind::None, &bad), None);
    assert!(error.unwrap_err().contains("rotor_efficiency"));
}

#[test]
fn with_the_estimator_gusts_cost_at_most_half_the_error() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let ideal = PhysicsSettings::default();
    let lagged = lag_and_noise();
    let runs = [
        ("rti", SolverMode::Rti, PlantKind::Rk4, &ideal),
        ("sqp", SolverMode::Sqp, PlantKind::Rk4, &ideal),
        ("rti, physics with motor lag and noise", SolverMode::Rti, PlantKind::Physics, &lagged),
    ];
    println!("| scenario | solver, plant | RMSE off / on (mm) | ratio | max e off / on (m) |");
    println!("|---|---|---|---:|---|");
    for file in ["circle_gust.toml", "circle_gust_1.0.toml", "circle_gust_1.5.toml"] {
        let (spec, scenarios, _) = scenario::resolve(None, root.join(file).to_str().unwrap(), None).unwrap();
        for &(label, mode, plant, physics) in &runs {
            let (off, on) = off_and_on(&spec, &scenarios[0], (mode, plant, physics), None);
            let ratio = on.rmse_norm_m / off.rmse_norm_m;
            println!(
                "| {file} | {label} | {:.2} / {:.2} | {ratio:.2} | {:.4} / {:.4} |",
                1e3 * off.rmse_norm_m,
                1e3 * on.rmse_norm_m,
                off.max_error_m,
                on.max_error_m
            );
            assert!(!on.lost && !on.flipped, "{file}, {label}: {on:?}");
            assert!(ratio <= 0.5, "{file}, {label}: RMSE {} with, {} without", on.rmse_norm_m, off.rmse_norm_m);
        }
    }
}

#[test]
fn without_a_disturbance_the_estimator_changes_little() {
    let spec = BenchmarkSpec::builtin();
    let ideal = PhysicsSettings::default();
    // On the physics plant the line takes off from the ground, whose contact
    // forces the filter must not learn as a disturbance.
    let plants = [("rk4", PlantKind::Rk4), ("physics", PlantKind::Physics)];
    for name in ["line", "circle", "lemniscate"] {
        for (mode, (plant_name, plant)) in
            [SolverMode::Rti, SolverMode::Sqp].into_iter().flat_map(|m| plants.map(|p| (m, p)))
        {
            let (off, on) = off_and_on(&spec, &builtin(&spec, name), (mode, plant, &ideal), None);
            println!(
                "{name} {mode} {plant_name}: RMSE {:.4} mm without, {:.4} mm with",
                1e3 * off.rmse_norm_m,
                1e3 * on.rmse_norm_m
            );
            // The physics plant integrates the rigid body with rapier's
            // first-order step, whose error the filter reads as a small force
            // (about 1e-4 N on the lemniscate) that moves the RMSE by 0.12 mm;
            // at a quarter of the spec's plant step it is within 5 % (below).
            let tolerance = if plant == PlantKind::Physics && name == "lemniscate" { 1.2 } else { 1.05 };
            assert!(
                on.rmse_norm_m <= tolerance * off.rmse_norm_m,
                "{name} {mode} {plant_name}: {} vs {}",
                on.rmse_norm_m,
                off.rmse_norm_m
            );
        }
    }
    let mut fine = spec.clone();
    fine.closed_loop.plant_step /= 4.0;
    let lemniscate = builtin(&fine, "lemniscate");
    let (off, on) = off_and_on(&fine, &lemniscate, (SolverMode::Rti, PlantKind::Physics, &ideal), None);
    println!(
        "lemniscate rti physics, plant step {} ms: RMSE {:.4} mm without, {:.4} mm with",
        1e3 * fine.closed_loop.plant_step,
        1e3 * off.rmse_norm_m,
        1e3 * on.rmse_norm_m
    );
    assert!(on.rmse_norm_m <= 1.05 * off.rmse_norm_m, "fine plant step: {} vs {}", on.rmse_norm_m, off.rmse_norm_m);
}

#[test]
fn the_true_force_bounds_what_the_filter_gives_under_wind() {
    // `EstimatorKind::Truth` hands the OCP the plant's force, as a perfect
    // estimator would: the filter's transient is at least that one, and both
    // beat the nominal controller.
    let spec = BenchmarkSpec::builtin();
    let wind = Scenario::builtin(&spec, "wind", Some(0.3)).unwrap().remove(0);
    let ideal = PhysicsSettings::default();
    let fly = |estimator| fly_one(&spec, &wind, &flight(SolverMode::Rti, PlantKind::Rk4, estimator, &ideal), None);
    let [none, ekf, truth] = [EstimatorKind::None, EstimatorKind::Ekf, EstimatorKind::Truth].map(|e| fly(e).unwrap());
    println!(
        "0.3 m g, RK4 plant, RTI: max e none / ekf / truth {:.4} / {:.4} / {:.4} m, final e {:.2e} / {:.2e} / {:.2e} m",
        none.max_error_m,
        ekf.max_error_m,
        truth.max_error_m,
        none.final_error_m,
        ekf.final_error_m,
        truth.final_error_m
    );
    assert!(truth.max_error_m <= ekf.max_error_m, "{truth:?} {ekf:?}");
    assert!(ekf.max_error_m < 0.5 * none.max_error_m, "{ekf:?} {none:?}");
    assert!(truth.final_error_m < 1e-3 && !truth.lost, "{truth:?}");
}

#[test]
fn two_fine_intervals_first_hold_a_push_of_1_8_mg_that_the_benchmark_grid_loses() {
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/wind_1.8_after_takeoff_grid.toml");
    let (spec, mut scenarios, _) = scenario::resolve(None, file.to_str().unwrap(), None).unwrap();
    let fine = scenarios.remove(0);
    assert_eq!(fine.settings.stage_steps.as_ref().map(Vec::len), Some(22));
    let uniform = Scenario { settings: Default::default(), ..fine.clone() };
    let flight = FlightSettings {
        constrained: true,
        tilt_max_deg: Some(80.0),
        ..FlightSettings::new(SolverMode::Sqp, PlantKind::Physics, EstimatorKind::Ekf)
    };
    let [on_grid, benchmark] = [&fine, &uniform].map(|sc| fly_one(&spec, sc, &flight, None).unwrap());
    println!(
        "1.8 m g after take-off, physics, SQP: max e {:.4} m on 2 x 10 ms + 20 x 50 ms, {:.4} m on 20 x 50 ms; solve p50 {:.2} / {:.2} ms",
        on_grid.max_error_m, benchmark.max_error_m, on_grid.solve_ms.p50, benchmark.solve_ms.p50
    );
    assert!(benchmark.lost && benchmark.max_error_m > 0.5, "{benchmark:?}");
    assert!(!on_grid.lost && !on_grid.flipped && on_grid.max_error_m < 0.5, "{on_grid:?}");
    // The yaw turns through 180 degrees on the way and the physics plant's
    // quaternion changes sign then; flipped back, it costs nothing.
    assert!(on_grid.final_error_m < 0.01, "{on_grid:?}");

    // Cut short at 10 SQP iterations (as a time budget does, but the same on
    // every machine): with the line search it still holds.
    let mut short = fine.clone();
    (short.settings.sqp_max_iter, short.settings.line_search) = (Some(10), Some(true));
    let capped = fly_one(&spec, &short, &flight, None).unwrap();
    println!(
        "  at most 10 SQP iterations with the line search: max e {:.4} m, {} steps at the limit",
        capped.max_error_m, capped.max_iteration_steps
    );
    assert!(capped.max_iteration_steps > 0, "{capped:?}");
    assert!(!capped.lost && capped.max_error_m < 0.5 && capped.final_error_m < 0.01, "{capped:?}");
}

#[test]
fn damping_keeps_rti_on_fine_grids_from_diverging_under_a_push_of_1_8_mg() {
    // On five 10 ms intervals first, full-step RTI falls into a period-2
    // oscillation of the body rates (the torque bang-bang between its
    // bounds) that the filter's onset of the push starts; the true force
    // does not start it. Levenberg-Marquardt damping stops it.
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/wind_1.8_after_takeoff_grid.toml");
    let (spec, mut scenarios, _) = scenario::resolve(None, file.to_str().unwrap(), None).unwrap();
    let mut fine = scenarios.remove(0);
    fine.settings.stage_steps = Some([vec![0.01; 5], vec![0.05; 19]].concat());
    let mut damped = fine.clone();
    damped.settings.levenberg_marquardt = Some(1.0);
    let flight = |estimator| FlightSettings {
        constrained: true,
        tilt_max_deg: Some(80.0),
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, estimator)
    };
    let plain = fly_one(&spec, &fine, &flight(EstimatorKind::Ekf), None).unwrap();
    let with_damping = fly_one(&spec, &damped, &flight(EstimatorKind::Ekf), None).unwrap();
    let true_force = fly_one(&spec, &fine, &flight(EstimatorKind::Truth), None).unwrap();
    println!(
        "1.8 m g after take-off, physics, RTI on 5 x 10 ms + 19 x 50 ms: max e {:.4} m, {:.4} m with λ = 1, {:.4} m with the true force",
        plain.max_error_m, with_damping.max_error_m, true_force.max_error_m
    );
    assert!(plain.max_error_m > 2.0, "{plain:?}");
    assert!(with_damping.max_error_m < 0.6 && with_damping.final_error_m < 0.01, "{with_damping:?}");
    assert!(!true_force.lost && true_force.max_error_m < 0.5, "{true_force:?}");
}

#[test]
fn the_innovation_gate_holds_a_push_of_1_8_mg_under_sensor_noise() {
    // The default force walk passes the sensor noise on to the force
    // estimate, which makes the plan give up thrust: the vehicle is blown
    // off and has not come back at the end. The gated filter walks 25
    // times slower and learns the push within a step or two.
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/wind_1.8_after_takeoff_noise.toml");
    let (spec, mut scenarios, _) = scenario::resolve(None, file.to_str().unwrap(), None).unwrap();
    let gated = scenarios.remove(0);
    assert_eq!(gated.settings.estimator_gate, Some(20.0));
    let plain = Scenario {
        settings: scenario::RunSettings { estimator_gate: None, ..gated.settings.clone() },
        ..gated.clone()
    };
    let flight = FlightSettings {
        constrained: true,
        physics: gated.physics.clone(),
        ..FlightSettings::new(SolverMode::Sqp, PlantKind::Physics, EstimatorKind::Ekf)
    };
    // Four noise seeds, nothing else drawn.
    let noise_only = Randomisation {
        wind_max: 0.0,
        mass_error: 0.0,
        inertia_error: 0.0,
        initial_offset: 0.0,
        sensor_noise: gated.physics.sensor_noise,
    };
    let plan = MonteCarloPlan { randomisation: noise_only, runs: 4, seed: 7 };
    let fly = |sc: &Scenario| -> Vec<Summary> {
        monte_carlo(&spec, sc, &flight, &plan, 2, || {}).into_iter().map(|r| r.outcome.unwrap()).collect()
    };
    let (without, with) = (fly(&plain), fly(&gated));
    let column =
        |runs: &[Summary], f: fn(&Summary) -> f64| runs.iter().map(|s| format!("{:.4}", f(s))).collect::<Vec<_>>();
    println!("1.8 m g after take-off with sensor noise, 4 noise seeds (max e / final e, m):");
    println!("  default walk: {:?} / {:?}", column(&without, |s| s.max_error_m), column(&without, |s| s.final_error_m));
    println!("  gated:        {:?} / {:?}", column(&with, |s| s.max_error_m), column(&with, |s| s.final_error_m));
    for (a, b) in without.iter().zip(&with) {
        assert!(a.lost && a.final_error_m > 0.1, "default walk: {a:?}");
        assert!(!b.flipped && b.max_error_m < 0.55 && b.final_error_m < 0.01, "gated: {b:?}");
        assert!(b.estimator_gate_openings.is_some_and(|n| n > 0), "{b:?}");
    }
    assert!(with.iter().filter(|s| !s.lost).count() >= 2, "{with:?}");
}
