//! Model error unknown to the controller: the plant's mass and inertia
//! differ from the OCP's, and the disturbance estimator (which estimates a
//! force and a torque, not mass or inertia) absorbs the difference.
//!
//! Each case flies the line and the circle (RTI), on the model as plant and
//! on the physics plant, with and without the estimator: with it nothing is
//! lost or flipped and the final error is within 1 cm.

use kestrel_app::report::Summary;
use kestrel_app::sim::{EstimatorKind, PlantKind, Scenario, SolverMode};
use kestrel_app::spec::BenchmarkSpec;
use kestrel_app::sweep::{Draw, FlightSettings, fly_one};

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

fn fly(spec: &BenchmarkSpec, name: &str, plant: PlantKind, estimator: EstimatorKind, error: &Draw) -> Summary {
    let scenario = Scenario::builtin(spec, name, None).unwrap().remove(0);
    let flight = FlightSettings { mode: SolverMode::Rti, plant, estimator };
    fly_one(spec, &scenario, &flight, Some(error), None).unwrap()
}

#[test]
fn the_estimator_absorbs_mass_and_inertia_error() {
    let spec = BenchmarkSpec::builtin();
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
            for plant in [PlantKind::Rk4, PlantKind::Physics] {
                let off = fly(&spec, name, plant, EstimatorKind::None, error);
                let on = fly(&spec, name, plant, EstimatorKind::Ekf, error);
                println!(
                    "| {what} | {name} | {} | {:.4} / {:.4} | {:.4} / {:.4} | {} / {} |",
                    plant.name(),
                    off.max_error_m,
                    on.max_error_m,
                    off.final_error_m,
                    on.final_error_m,
                    off.lost || off.flipped,
                    on.lost || on.flipped,
                );
                if on.lost || on.flipped || on.final_error_m > 0.01 {
                    failures.push(format!("{what}, {name}, {}: {on:?}", plant.name()));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
