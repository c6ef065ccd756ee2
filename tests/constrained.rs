//! The constrained variant of the benchmark OCP (`data/benchmark/constrained.toml`):
//! exact per-rotor thrust limits as hard linear rows, a soft tilt limit (the
//! model's path constraint) and a soft floor, solved by both QP engines on
//! the benchmark's reference windows.

use kestrel::nalgebra::Vector4;
use kestrel::sqp::{SqpSettings, SqpStatus};
use kestrel_app::benchmark::ConstrainedOcpConfig;
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::spec::BenchmarkSpec;

fn reference(name: &str) -> Instance {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/reference").join(name);
    Instance::load(&path).unwrap()
}

fn solve(config: &ConstrainedOcpConfig, instance: &Instance, engine: &str) -> (quadrotor::Solver, SqpStatus) {
    let mut ocp = config.build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let settings = SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-8);
    let mut solver = match engine {
        "riccati" => quadrotor::Solver::with_riccati(ocp, settings).unwrap(),
        _ => quadrotor::Solver::with_clarabel(ocp, settings).unwrap(),
    };
    let mut hover = kestrel::nalgebra::SVector::<f64, { quadrotor::NX }>::zeros();
    hover.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
    hover[state::QW] = 1.0;
    let u = kestrel::nalgebra::SVector::from(config.base.hover_input());
    solver.set_constant_guess(&hover, &u).unwrap();
    let status = solver.solve().unwrap().status;
    (solver, status)
}

#[test]
fn the_constrained_variant_is_built_from_its_spec() {
    let spec = BenchmarkSpec::builtin();
    let config = ConstrainedOcpConfig::from_spec(&spec).unwrap();
    assert_eq!(config.f_max, spec.vehicle.f_max());
    assert!((config.tilt_cos - 60f64.to_radians().cos()).abs() < 1e-15);
    assert_eq!(config.z_min, 0.0);
    assert_eq!((config.floor_penalty.l1_lower, config.floor_penalty.l2_lower), (100.0, 10000.0));
    assert_eq!((config.tilt_penalty.l1_lower, config.tilt_penalty.l2_lower), (100.0, 1000.0));
    assert_eq!(config.floor_penalty.l1_upper, 0.0, "the limits are one-sided");
    let ocp = config.build().unwrap();
    assert_eq!((ocp.dims().ng, ocp.dims().nh), (4, 1));
    assert!(ocp.input_bounds(0).0.iter().all(|b| *b == f64::NEG_INFINITY), "no rotor box");
    // Unknown keys and unimplemented choices are errors.
    let typo = include_str!("../data/benchmark/constrained.toml").replace("soft_l1 = 100.0", "soft_1l = 100.0");
    assert!(ConstrainedOcpConfig::from_toml(&spec, &typo).unwrap_err().contains("soft_1l"));
    let soft = include_str!("../data/benchmark/constrained.toml")
        .replace("per_rotor_thrust = \"hard\"", "per_rotor_thrust = \"soft\"");
    assert!(ConstrainedOcpConfig::from_toml(&spec, &soft).unwrap_err().contains("hard"));
}

#[test]
fn rotor_limits_hold_and_both_engines_agree_on_the_constrained_variant() {
    let spec = BenchmarkSpec::builtin();
    let config = ConstrainedOcpConfig::from_spec(&spec).unwrap();
    for name in ["circle_t0.50_saturated.json", "line_t0.50_nominal.json"] {
        let instance = reference(name);
        let (a, status_a) = solve(&config, &instance, "riccati");
        let (b, status_b) = solve(&config, &instance, "clarabel");
        assert_eq!((status_a, status_b), (SqpStatus::Converged, SqpStatus::Converged), "{name}");
        let mut highest = 0.0f64;
        for u in a.inputs() {
            let thrusts = config.inverse_mixer * Vector4::from_column_slice(u.as_slice());
            for f in thrusts.iter() {
                assert!(
                    (-1e-7..=config.f_max + 1e-7).contains(f),
                    "{name}: rotor thrust {f} outside [0, {}]",
                    config.f_max
                );
                highest = highest.max(*f);
            }
        }
        let dx = a.states().iter().zip(b.states()).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
        let du = a.inputs().iter().zip(b.inputs()).map(|(p, q)| (p - q).amax()).fold(0.0, f64::max);
        println!(
            "{name}: highest rotor thrust {highest:.4} N of {:.4}; engines differ by {dx:.1e} / {du:.1e}; cost {:.6}",
            config.f_max,
            a.cost()
        );
        assert!(dx <= 1e-6 && du <= 1e-6, "{name}: engines differ by {dx:e}, {du:e}");
        assert!((a.cost() - b.cost()).abs() <= 1e-8 * a.cost().abs().max(1.0), "{name}: costs differ");
    }
}
