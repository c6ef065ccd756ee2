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
use kestrel_app::sim::estimator::{QuadrotorEkf, ground_contact, quadrotor_ekf, quadrotor_ekf_settings};
use kestrel_app::sim::{EstimatorKind, PhysicsSettings, PlantKind, Scenario, SolverMode};
use kestrel_app::spec::BenchmarkSpec;
use kestrel_app::sweep::{Draw, FlightSettings, Randomisation, fly_one};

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
    let mut lagged = quadrotor_ekf(&level(1.0), &p, Some(0.03), &hover).unwrap();
    let mut instant = quadrotor_ekf(&level(1.0), &p, None, &hover).unwrap();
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
    let mut ekf = quadrotor_ekf(&level(0.0), &p, None, &hover).unwrap();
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
