//! The estimator on motors that lag the command (physics plant,
//! `motor_time_constant`), with sensor noise, mass and inertia error and
//! wind: told the lag (`motor_time_constant` of the controller side), the
//! filter predicts with the lagged command and every run of the sweep's
//! draws flies to the end within 1 cm; the filter's lag and hold are
//! checked on their own.
//!
//! Every run is printed (`-- --nocapture`).

use kestrel::Model;
use kestrel::estimate::EstimateError;
use kestrel::nalgebra::SVector;
use kestrel_app::models::quadrotor::{self, Quadrotor, state};
use kestrel_app::sim::estimator::{
    QuadrotorEkf, SLIDING_SPEED, deliverable_input, driven, ground_contact, held_in_contact, quadrotor_ekf,
    quadrotor_ekf_settings,
};
use kestrel_app::sim::{EstimatorKind, PhysicsSettings, PlantKind, Scenario, SolverMode};
use kestrel_app::spec::BenchmarkSpec;
use kestrel_app::sweep::{self, Draw, FlightSettings, Randomisation, fly_one};

/// The ranges of `kestrel sweep line --plant physics --sensor-noise
/// --mass-error 0.3 --inertia-error 0.3 --wind-max 0.3 --initial-offset 0`.
fn ranges() -> Randomisation {
    Randomisation {
        wind_max: 0.3,
        mass_error: 0.3,
        inertia_error: 0.3,
        initial_offset: 0.0,
        sensor_noise: Some([1e-3, 1e-2, 1e-3, 1e-2]),
    }
}

#[test]
fn lagging_motors_are_flown_with_the_estimator_told_the_lag() {
    let spec = BenchmarkSpec::builtin();
    let ranges = ranges();
    println!("| lag (ms) | run | mass | succeeded | max e (m) | final e (m) |");
    println!("|---:|---:|---:|---|---:|---:|");
    let mut failures = Vec::new();
    for tau in [0.02, 0.03] {
        let mut scenario = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
        scenario.settings.motor_time_constant = Some(tau);
        let flight = FlightSettings {
            physics: PhysicsSettings {
                motor_time_constant: Some(tau),
                sensor_noise: ranges.sensor_noise,
                ..PhysicsSettings::default()
            },
            ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, EstimatorKind::Ekf)
        };
        for index in 0..6 {
            let draw = Draw::new(1, index, &ranges);
            let s = fly_one(&spec, &scenario, &flight, Some(&draw)).unwrap();
            let ok = !(s.lost || s.flipped || s.diverged);
            println!(
                "| {:.0} | {index} | {:.3} | {ok} | {:.4} | {:.4} |",
                tau * 1e3,
                draw.mass_factor,
                s.max_error_m,
                s.final_error_m
            );
            if !ok || s.final_error_m > 0.01 {
                failures.push(format!("lag {tau} run {index}: final {:.4} m, ok {ok}", s.final_error_m));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

fn level(z: f64) -> SVector<f64, { quadrotor::NX }> {
    SVector::from_fn(|i, _| match i {
        state::QW => 1.0,
        state::PZ => z,
        _ => 0.0,
    })
}

#[test]
fn the_filter_predicts_with_the_lagged_command() {
    let p = Quadrotor::default_parameters();
    let hover = SVector::<f64, { quadrotor::NU }>::from_column_slice(&[0.265, 0.0, 0.0, 0.0]);
    let climb = SVector::<f64, { quadrotor::NU }>::from_column_slice(&[0.4, 0.0, 0.0, 0.0]);
    let dt = 0.01;
    let mut lagged = quadrotor_ekf(&level(1.0), &p, Some(0.03), None, &hover).unwrap();
    let mut instant = quadrotor_ekf(&level(1.0), &p, None, None, &hover).unwrap();
    lagged.predict(&climb, dt).unwrap();
    instant.predict(&climb, dt).unwrap();
    // The acting input moved towards the command by 1 - e^{-h/τ}.
    let acting = lagged.acting_input().unwrap()[0];
    let expected = 0.4 + (0.265 - 0.4) * (-dt / 0.03f64).exp();
    assert!((acting - expected).abs() < 1e-12, "acting {acting}, expected {expected}");
    assert!(instant.acting_input().is_none());
    // Less thrust acted, so the lagged prediction climbs less.
    let (vz_lag, vz_now) = (lagged.state()[state::VZ], instant.state()[state::VZ]);
    assert!(vz_lag > 0.0 && vz_lag < 0.5 * vz_now, "vz lagged {vz_lag}, instant {vz_now}");
    let mut bad = quadrotor_ekf_settings();
    bad.input_time_constant = Some(-0.01);
    let err = QuadrotorEkf::new(&bad, &level(1.0), &p).unwrap_err();
    assert!(matches!(&err, EstimateError::Settings(m) if m.contains("input_time_constant")), "{err}");
}

#[test]
fn held_parameters_keep_their_estimate_through_updates() {
    let p = Quadrotor::default_parameters();
    let hover = SVector::<f64, { quadrotor::NU }>::from_column_slice(&[0.265, 0.0, 0.0, 0.0]);
    let mut ekf = quadrotor_ekf(&level(0.0), &p, None, None, &hover).unwrap();
    assert!(matches!(ekf.hold_parameters(&[true; 5]), Err(EstimateError::Settings(_))));
    ekf.hold_parameters(&[true; 6]).unwrap();
    // A vehicle held up by the ground while no thrust is commanded: the
    // measurement says it did not fall, which would read as lift.
    let idle = SVector::<f64, { quadrotor::NU }>::zeros();
    let before = *ekf.parameters();
    for _ in 0..20 {
        ekf.step(&idle, 0.01, level(0.0).as_slice()).unwrap();
    }
    assert_eq!(ekf.parameters(), &before);
    let c = ekf.covariance();
    assert!((0..c.nrows()).all(|i| (0..c.ncols()).all(|j| c[(i, j)] == c[(j, i)])), "covariance not symmetric");
    ekf.hold_parameters(&[false; 6]).unwrap();
    for _ in 0..20 {
        ekf.step(&idle, 0.01, level(0.0).as_slice()).unwrap();
    }
    assert!(ekf.parameters()[quadrotor::param::FEXT_Z] > 0.05, "released, the filter reads the contact as lift");
    // The footprint test: level on the ground, and 1 cm up.
    assert!(ground_contact(&level(0.0), 0.045));
    assert!(!ground_contact(&level(0.01), 0.045));
}

/// The 0.3 m g wind along x from the ground, physics plant with a 20 ms
/// motor lag and sensor noise, constrained OCP, the estimator told the lag
/// (`kestrel wind-sweep --plant physics --ocp constrained --fractions 0.3
/// --motor-time-constant 0.02 --estimator-motor-time-constant 0.02
/// --sensor-noise`). The wind drags the vehicle along the ground on one edge
/// before it lifts off; with the horizontal force held through that slide
/// the max error was 0.090 m, released while sliding faster than 0.1 m/s
/// 0.058 m, and released while driven (faster than 0.08 m/s and than the
/// prediction) 0.049 m, with the filter predicting the wrench the rotors
/// deliver.
#[test]
fn a_wind_that_drags_the_vehicle_before_lift_off_is_learnt_while_it_slides() {
    let spec = BenchmarkSpec::builtin();
    let ekf = lagged_wind_from_the_ground(&spec, None);
    assert!(!ekf.lost && !ekf.flipped, "{ekf:?}");
    assert!(ekf.final_error_m <= 5e-3, "final error {} m", ekf.final_error_m);
    assert!(ekf.max_error_m <= 0.055, "max error {} m", ekf.max_error_m);
}

/// The same flight with two 10 ms intervals at the start of the OCP grid
/// (`--stage-steps 2x0.01,20x0.05`): the first input the plan holds is then
/// the one the vehicle flies for one control period, and the transient is
/// less than half of that on the benchmark's 50 ms grid (0.021 against
/// 0.049 m).
#[test]
fn fine_first_intervals_cut_the_lagged_transient() {
    let spec = BenchmarkSpec::builtin();
    let grid = [vec![0.01; 2], vec![0.05; 20]].concat();
    let benchmark = lagged_wind_from_the_ground(&spec, None);
    let fine = lagged_wind_from_the_ground(&spec, Some(grid));
    println!(
        "max e {:.4} m on the 2 x 10 ms grid, {:.4} m on the benchmark grid",
        fine.max_error_m, benchmark.max_error_m
    );
    assert!(!fine.lost && !fine.flipped && fine.final_error_m <= 5e-3, "{fine:?}");
    assert!(fine.max_error_m <= 0.65 * benchmark.max_error_m, "{} vs {}", fine.max_error_m, benchmark.max_error_m);
}

/// RTI on the constrained OCP, `stage_steps` its grid, the estimator on:
/// its summary.
fn lagged_wind_from_the_ground(spec: &BenchmarkSpec, stage_steps: Option<Vec<f64>>) -> kestrel_app::report::Summary {
    let mut wind = Scenario::builtin(spec, "wind", Some(0.3)).unwrap();
    wind[0].settings.motor_time_constant = Some(0.02);
    wind[0].settings.stage_steps = stage_steps;
    let flight = FlightSettings {
        constrained: true,
        physics: PhysicsSettings {
            motor_time_constant: Some(0.02),
            sensor_noise: ranges().sensor_noise,
            ..PhysicsSettings::default()
        },
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, EstimatorKind::Ekf)
    };
    let mut points = sweep::wind_sweep(spec, &wind, &flight, 2, || {});
    println!("{}", sweep::wind_table(&points));
    points.remove(0).estimated.unwrap()
}

#[test]
fn a_vehicle_driven_along_the_ground_releases_only_its_horizontal_force() {
    let predicted = level(0.0);
    let mut x = level(0.0);
    assert!(!driven(&x, &predicted));
    x[state::VY] = 0.9 * SLIDING_SPEED;
    assert!(!driven(&x, &predicted), "slower than the threshold");
    x[state::VX] = 0.5 * SLIDING_SPEED;
    assert!(driven(&x, &predicted), "the horizontal speed, not one axis, decides");
    // Friction only brakes: a vehicle slower along its motion than the
    // prediction is braked by the ground, not driven.
    let mut ahead = x;
    ahead[state::VX] *= 1.2;
    ahead[state::VY] *= 1.2;
    assert!(!driven(&x, &ahead), "slower than predicted");
    assert!(driven(&ahead, &x), "faster than predicted");
    assert_eq!(held_in_contact(true, false, true), [true; 6]);
    assert_eq!(held_in_contact(true, true, true), [false, false, true, true, true, true]);
    assert_eq!(held_in_contact(false, true, true), [false; 6]);
    assert_eq!(held_in_contact(true, true, false), [false, false, true, false, false, false]);
    assert_eq!(held_in_contact(true, false, false), [true, true, true, false, false, false]);
    assert_eq!(held_in_contact(false, false, false), [false; 6]);
}

#[test]
fn the_filter_predicts_with_the_wrench_the_rotors_deliver() {
    let vehicle = BenchmarkSpec::builtin().vehicle;
    let (mixer, inverse, f_max) = (vehicle.mixer(), vehicle.inverse_mixer(), vehicle.f_max());
    let hover = SVector::<f64, 4>::from([vehicle.hover_thrust(), 0.0, 0.0, 0.0]);
    let same = deliverable_input(&hover, &mixer, &inverse, f_max);
    assert!((same - hover).norm() < 1e-12, "a command the rotors can give is delivered as it is: {same:?}");
    // Full thrust and a roll torque: rotors 2 and 4 would need more than
    // F_max and less, so the thrust falls short and so does the torque.
    let full_and_roll = SVector::<f64, 4>::from([4.0 * f_max, 1e-3, 0.0, 0.0]);
    let delivered = deliverable_input(&full_and_roll, &mixer, &inverse, f_max);
    let rotors = inverse * delivered;
    assert!(rotors.iter().all(|&f| (-1e-12..=f_max + 1e-12).contains(&f)), "{rotors:?}");
    assert!(delivered[0] < full_and_roll[0] - 1e-6 && delivered[1] > 0.0, "{delivered:?}");
    // A torque that needs a negative thrust from one rotor at low thrust.
    let low_and_pitch = SVector::<f64, 4>::from([0.02, 0.0, 5e-3, 0.0]);
    let delivered = deliverable_input(&low_and_pitch, &mixer, &inverse, f_max);
    assert!(delivered[0] > low_and_pitch[0] && delivered[2] < low_and_pitch[2], "{delivered:?}");
}

/// Draw 12 of seed 1 at a 30 ms lag: a heavy vehicle (mass +16 %) under a
/// 0.22 m g headwind that takes off at full thrust. A filter predicting with
/// the command read the thrust the rotors could not give as a force four
/// times the wind, and the vehicle tilted to 60 degrees and flipped.
#[test]
fn a_heavy_vehicle_taking_off_at_full_thrust_is_flown() {
    let spec = BenchmarkSpec::builtin();
    let mut scenario = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    scenario.settings.motor_time_constant = Some(0.03);
    let flight = FlightSettings {
        physics: PhysicsSettings {
            motor_time_constant: Some(0.03),
            sensor_noise: ranges().sensor_noise,
            ..PhysicsSettings::default()
        },
        ..FlightSettings::new(SolverMode::Rti, PlantKind::Physics, EstimatorKind::Ekf)
    };
    let draw = Draw::new(1, 12, &ranges());
    assert!(draw.mass_factor > 1.15, "the draw is the heavy one: {draw:?}");
    let s = fly_one(&spec, &scenario, &flight, Some(&draw)).unwrap();
    println!(
        "heavy draw: max e {:.4} m, final e {:.4} m, max tilt {:.1} deg",
        s.max_error_m, s.final_error_m, s.max_tilt_deg
    );
    assert!(!(s.lost || s.flipped || s.diverged), "{s:?}");
    assert!(s.final_error_m <= 0.01, "{s:?}");
}
