//! The Riccati interior point's warm start on the constrained benchmark
//! variant (four hard rotor rows per stage, a soft tilt row, a soft floor),
//! flown in closed loop on the `rk4` plant: each warm-started QP starts next
//! to the shifted previous solution, so it takes about one iteration (the
//! start that lifted every multiplier to 1e-3 of the largest, which a soft
//! row's L1 penalty of 100 sets, took 3-4), and the closed loop is the one
//! of the nominal OCP (the limits are not reached on the circle).

use kestrel::qp::riccati::RiccatiSettings;
use kestrel_app::benchmark::ConstrainedOcpConfig;
use kestrel_app::models::quadrotor;
use kestrel_app::report::Summary;
use kestrel_app::sim::plant::Rk4Plant;
use kestrel_app::sim::scenario::Scenario;
use kestrel_app::sim::{ClosedLoopConfig, SolverMode, fly, fly_rk4};
use kestrel_app::spec::BenchmarkSpec;

fn fly_circle(mode: SolverMode, constrained: bool) -> Summary {
    let spec = BenchmarkSpec::builtin();
    let scenarios = Scenario::builtin(&spec, "circle", None).expect("built-in scenario");
    let mut config = ClosedLoopConfig::from_spec(&spec, mode);
    let log = if constrained {
        let variant =
            ConstrainedOcpConfig { base: config.ocp.clone(), ..ConstrainedOcpConfig::from_spec(&spec).unwrap() };
        let solver = quadrotor::Solver::with_riccati_settings(
            variant.build().expect("constrained OCP"),
            config.sqp_settings(),
            RiccatiSettings::realtime(),
        )
        .expect("solver");
        config.constrained = Some(variant);
        let start = scenarios[0].trajectory.start();
        let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &start).expect("plant");
        fly(&config, &scenarios[0], solver, &mut plant, |_, _| {})
    } else {
        fly_rk4(&config, &scenarios[0], |_, _| {})
    };
    Summary::of(&log.expect("closed loop"))
}

fn assert_same_closed_loop(constrained: &Summary, nominal: &Summary) {
    assert_eq!(constrained.failed_steps, 0);
    for axis in 0..3 {
        let (c, n) = (constrained.rmse_m[axis], nominal.rmse_m[axis]);
        assert!((c - n).abs() <= 1e-3 * n, "axis {axis}: constrained RMSE {c} vs nominal {n}");
    }
}

/// RTI: prepare's speculative QP in one iteration and the feedback's hot
/// start (counted as one): about 2 per step.
#[test]
fn constrained_rti_circle_takes_one_iteration_per_warm_started_qp() {
    let constrained = fly_circle(SolverMode::Rti, true);
    assert!(constrained.qp_iterations.mean <= 2.2, "QP iterations per step: {:?}", constrained.qp_iterations);
    assert_same_closed_loop(&constrained, &fly_circle(SolverMode::Rti, false));
}

/// SQP: about one QP iteration per SQP iteration.
#[test]
fn constrained_sqp_circle_takes_one_iteration_per_warm_started_qp() {
    let constrained = fly_circle(SolverMode::Sqp, true);
    let per_sqp_iteration = constrained.qp_iterations.mean / constrained.sqp_iterations.mean;
    assert!(
        per_sqp_iteration <= 1.2,
        "QP iterations per SQP iteration: {per_sqp_iteration} ({:?} / {:?})",
        constrained.qp_iterations,
        constrained.sqp_iterations
    );
    assert_same_closed_loop(&constrained, &fly_circle(SolverMode::Sqp, false));
}

#[test]
fn warm_start_mu_must_be_positive() {
    for bad in [0.0, -1e-8, f64::NAN, f64::INFINITY] {
        let settings = RiccatiSettings { warm_start_mu: bad, ..RiccatiSettings::default() };
        let message = settings.validate().expect_err("invalid warm_start_mu accepted");
        assert!(message.contains("warm_start_mu"), "{message}");
    }
    assert!(RiccatiSettings::realtime().validate().is_ok());
}
