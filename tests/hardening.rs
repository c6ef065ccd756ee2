//! Hostile input to the public API: each case is a typed error (or a
//! correct answer), never a panic, and the object stays usable.

use kestrel::nalgebra::SVector;
use kestrel::ocp::OcpError;
use kestrel::qp::riccati::{RiccatiQp, RiccatiSettings};
use kestrel::qp::{OcpQp, OcpQpSolution, QpDims, QpError, QpSolver, SoftRows};
use kestrel::sqp::{SolverError, SqpSettings};
use kestrel_app::benchmark::{QuadrotorOcpConfig, align_attitude, check_attitude};
use kestrel_app::models::quadrotor;
use kestrel_app::sim::{ClosedLoopConfig, SimError, SolverMode};
use kestrel_app::spec::BenchmarkSpec;

fn config() -> QuadrotorOcpConfig {
    QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin())
}

#[test]
fn riccati_settings_are_validated() {
    type Break = fn(&mut RiccatiSettings);
    let broken: [(&str, Break); 6] = [
        ("step_fraction", |s| s.step_fraction = f64::NAN),
        ("step_fraction", |s| s.step_fraction = 1.0),
        ("tol_stat", |s| s.tol_stat = 0.0),
        ("tol_comp", |s| s.tol_comp = f64::INFINITY),
        ("regularization", |s| s.regularization = -1.0),
        ("max_iter", |s| s.max_iter = 0),
    ];
    for (field, apply) in broken {
        let mut settings = RiccatiSettings::realtime();
        apply(&mut settings);
        let message = settings.validate().unwrap_err();
        assert!(message.contains(field), "{message}");
        let ocp = config().build().unwrap();
        match quadrotor::Solver::with_riccati_settings(ocp, SqpSettings::default(), settings.clone()) {
            Err(SolverError::Settings(m)) => assert!(m.contains(field), "{m}"),
            other => panic!("{field}: expected a settings error, got {other:?}"),
        }
        // An engine built directly refuses to solve with them.
        let dims = QpDims::new(3, vec![]);
        let mut engine = RiccatiQp::<13, 4>::new(dims.clone(), settings);
        let qp = OcpQp::<13, 4>::new(dims.clone());
        let mut solution = OcpQpSolution::new(&dims);
        assert!(matches!(engine.solve(&qp, &mut solution), Err(QpError::Setup(m)) if m.contains(field)));
    }
}

/// A small well-posed QP: identity Hessians, identity dynamics, input box.
fn small_qp(n: usize) -> OcpQp<2, 1> {
    let mut qp = OcpQp::new(QpDims {
        ng: 1,
        soft: SoftRows { general: vec![0], ..SoftRows::default() },
        ..QpDims::new(n, vec![0])
    });
    for k in 0..n {
        qp.A[k] = kestrel::nalgebra::SMatrix::identity();
        qp.B[k][(1, 0)] = 0.1;
        qp.Q[k] = kestrel::nalgebra::SMatrix::identity();
        qp.R[k] = kestrel::nalgebra::SMatrix::identity();
        qp.lbu[k][0] = -1.0;
        qp.ubu[k][0] = 1.0;
    }
    qp.Q[n] = kestrel::nalgebra::SMatrix::identity();
    qp.x0 = SVector::from([1.0, -1.0]);
    qp
}

#[test]
fn qp_vectors_that_disagree_with_their_dimensions_are_errors() {
    let n = 5;
    let good = small_qp(n);
    let mut engine = RiccatiQp::<2, 1>::new(good.dims.clone(), RiccatiSettings::default());
    let mut solution = OcpQpSolution::new(&good.dims);
    let reference = engine.solve(&good, &mut solution).map(|_| solution.u.clone()).unwrap();
    type Break = fn(&mut OcpQp<2, 1>);
    let breaks: [(&str, Break); 7] = [
        ("`A`", |qp| {
            qp.A.pop();
        }),
        ("`q`", |qp| {
            qp.q.pop();
        }),
        ("`lbx`", |qp| qp.lbx[2] = kestrel::nalgebra::DVector::zeros(3)),
        ("`ug`", |qp| qp.ug.push(kestrel::nalgebra::DVector::zeros(1))),
        ("`C` at stage 1", |qp| qp.C[1] = kestrel::nalgebra::DMatrix::zeros(2, 2)),
        ("`D` at stage 0", |qp| qp.D[0] = kestrel::nalgebra::DMatrix::zeros(1, 3)),
        ("`zl` at stage 2", |qp| qp.zl[2] = kestrel::nalgebra::DVector::zeros(4)),
    ];
    for (field, apply) in breaks {
        let mut qp = good.clone();
        apply(&mut qp);
        match engine.solve(&qp, &mut solution) {
            Err(QpError::Setup(m)) => assert!(m.contains(field), "{field}: {m}"),
            other => panic!("{field}: expected a setup error, got {other:?}"),
        }
    }
    // Soft-row indices that name no row, or one row twice.
    type BreakDims = fn(&mut QpDims);
    let bad_dims: [(&str, BreakDims); 2] = [
        ("`soft.general`", |d| d.soft.general = vec![3]),
        ("`soft.input` holds 0 twice", |d| d.soft.input = vec![0, 0]),
    ];
    for (field, apply) in bad_dims {
        let mut dims = good.dims.clone();
        apply(&mut dims);
        let mut broken = RiccatiQp::<2, 1>::new(dims.clone(), RiccatiSettings::default());
        let mut qp = good.clone();
        qp.dims = dims;
        match broken.solve(&qp, &mut solution) {
            Err(QpError::Setup(m)) => assert!(m.contains(field), "{field}: {m}"),
            other => panic!("{field}: expected a setup error, got {other:?}"),
        }
    }
    let mut short = OcpQpSolution::new(&good.dims);
    short.u.pop();
    assert!(matches!(engine.solve(&good, &mut short), Err(QpError::Setup(m)) if m.contains("`u`")));
    // Still usable, with the same answer.
    engine.solve(&good, &mut solution).unwrap();
    for (a, b) in solution.u.iter().zip(&reference) {
        assert!((a - b).amax() < 1e-9);
    }
}

#[test]
fn a_cost_without_outputs_or_with_absurd_sizes_is_rejected() {
    let mut ocp = config().build().unwrap();
    assert!(matches!(ocp.set_stage_cost(0, &[], &[], &[]), Err(OcpError::Invalid { field: "ny", .. })));
    assert!(matches!(ocp.set_terminal_cost(0, &[], &[]), Err(OcpError::Invalid { field: "ny_e", .. })));
    assert!(matches!(ocp.set_stage_cost(usize::MAX / 2, &[], &[], &[]), Err(OcpError::Invalid { .. })));
    assert!(matches!(ocp.set_terminal_cost(usize::MAX, &[0.0; 13], &[0.0]), Err(OcpError::Invalid { .. })));
    // The OCP is unchanged and still solves.
    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default()).unwrap();
    let mut x = SVector::<f64, 13>::zeros();
    x[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x, &SVector::from(config().hover_input())).unwrap();
    solver.ocp_mut().set_x0(x.as_slice()).unwrap();
    solver.solve().unwrap();
}

#[test]
fn shifting_by_huge_or_bad_steps_does_not_overflow() {
    let ocp = config().build().unwrap();
    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default()).unwrap();
    let mut x = SVector::<f64, 13>::zeros();
    x[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x, &SVector::from(config().hover_input())).unwrap();
    for dt in [1e300, f64::MAX, 1e18] {
        solver.shift(dt).unwrap();
    }
    for dt in [f64::NAN, f64::INFINITY, -1.0] {
        assert!(matches!(solver.shift(dt), Err(SolverError::Settings(_))));
    }
    assert!(solver.states().iter().all(|s| s.iter().all(|v| v.is_finite())));
}

#[test]
fn closed_loops_that_would_exhaust_memory_or_time_are_refused_before_they_start() {
    let spec = BenchmarkSpec::builtin();
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    for (duration, needle) in [
        (1e300, "more than the limit"),
        (1e7, "more than the limit"),
        (f64::NAN, "finite"),
        (-1.0, "not negative"),
        (0.001, "shorter than one control period"),
    ] {
        match config.control_steps(duration) {
            Err(SimError::Config(m)) => assert!(m.contains(needle), "{duration}: {m}"),
            other => panic!("{duration}: expected a config error, got {other:?}"),
        }
    }
    let tiny_plant_step = ClosedLoopConfig { plant_step: 1e-10, ..config.clone() };
    assert!(matches!(tiny_plant_step.control_steps(10.0), Err(SimError::Config(m)) if m.contains("plant steps")));
    assert_eq!(config.control_steps(10.0).unwrap(), 1000);
}

#[test]
fn attitudes_in_a_given_state_are_checked() {
    let mut x = vec![0.0; 13];
    x[quadrotor::state::QW] = 1.0005;
    let warnings = check_attitude(&mut x).unwrap();
    assert!(warnings[0].contains("normalised") && (x[quadrotor::state::QW] - 1.0).abs() < 1e-15);
    x[quadrotor::state::QW] = 0.0;
    x[quadrotor::state::QX] = 1.0;
    assert!(check_attitude(&mut x).unwrap().iter().any(|w| w.contains("upside down")));
    for bad in [0.0, 0.9, f64::NAN] {
        let mut x = vec![0.0; 13];
        x[quadrotor::state::QW] = bad;
        assert!(check_attitude(&mut x).is_err(), "{bad}");
    }
    assert!(check_attitude(&mut [1.0; 4]).is_err());
}

/// A measured quaternion in the other hemisphere than the last one is
/// flipped back (the same attitude), one in the same is left alone, the
/// first one is kept as it is, and the rest of the state never changes.
#[test]
fn a_quaternion_that_changes_sign_is_put_back_in_the_last_hemisphere() {
    use quadrotor::state::{PX, QW, QX, QY, QZ, WZ};
    let mut x = vec![0.0; 13];
    (x[PX], x[WZ]) = (1.5, -4.0);
    (x[QW], x[QX], x[QZ]) = (0.009, -0.506, 0.862);
    let previous = [0.008, 0.507, 0.014, -0.862];
    let mut last = Some(previous);
    assert!(align_attitude(&mut x, &mut last));
    assert_eq!((x[QW], x[QX], x[QZ]), (-0.009, 0.506, -0.862));
    assert_eq!((x[PX], x[WZ]), (1.5, -4.0));
    assert_eq!(last, Some([x[QW], x[QX], x[QY], x[QZ]]), "the flipped one is the last one now");
    let kept = x.clone();
    assert!(!align_attitude(&mut x, &mut Some(previous)));
    assert_eq!(x, kept);
    let mut first = None;
    assert!(!align_attitude(&mut x, &mut first) && x == kept && first.is_some());
    let mut unchanged = Some(previous);
    assert!(!align_attitude(&mut [1.0; 4], &mut unchanged), "a wrong length is left alone");
    assert_eq!(unchanged, Some(previous));
}

#[test]
fn a_spent_time_budget_returns_the_iterate_with_its_status() {
    use kestrel::sqp::SqpStatus;
    use std::time::Duration;
    let config = config();
    let settings = SqpSettings { time_limit: Some(Duration::from_nanos(1)), ..SqpSettings::default() };
    let mut solver = quadrotor::Solver::with_riccati(config.build().unwrap(), settings).unwrap();
    let mut x = SVector::<f64, 13>::zeros();
    x[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x, &SVector::from(config.hover_input())).unwrap();
    // Far from the guess: needs several iterations, gets one.
    x[quadrotor::state::PX] = 1.0;
    solver.ocp_mut().set_x0(x.as_slice()).unwrap();
    let report = solver.solve().unwrap();
    assert_eq!((report.status, report.sqp_iterations), (SqpStatus::TimeLimit, 1));
    assert!(solver.inputs().iter().all(|u| u.iter().all(|v| v.is_finite())));
    let zero = SqpSettings { time_limit: Some(Duration::ZERO), ..SqpSettings::default() };
    assert!(matches!(zero.validate(), Err(SolverError::Settings(m)) if m.contains("time_limit")));
}

#[test]
fn huge_but_finite_data_is_reported_as_badly_scaled_not_infeasible() {
    use kestrel::qp::MAX_MAGNITUDE;
    let config = config();
    let mut x = SVector::<f64, 13>::zeros();
    x[quadrotor::state::QW] = 1.0;
    let hover = SVector::from(config.hover_input());
    type Scale = fn(&mut quadrotor::Ocp, &mut SVector<f64, 13>);
    let cases: [(&str, Scale); 3] = [
        ("weights 1e308", |ocp, _| ocp.set_weight_diag(&[1e308; 17]).unwrap()),
        ("x0 1e20", |_, x| x[quadrotor::state::PX] = 1e20),
        ("x0 1e150", |_, x| x[quadrotor::state::PX] = 1e150),
    ];
    for (what, apply) in cases {
        let mut ocp = config.build().unwrap();
        let mut x0 = x;
        apply(&mut ocp, &mut x0);
        let mut solver =
            quadrotor::Solver::with_riccati(ocp, SqpSettings { max_iter: 5, ..SqpSettings::default() }).unwrap();
        solver.set_constant_guess(&x, &hover).unwrap();
        solver.ocp_mut().set_x0(x0.as_slice()).unwrap();
        match solver.solve() {
            Err(SolverError::Qp { source: QpError::Infeasible, .. }) => panic!("{what}: reported as infeasible"),
            Err(e) => println!("{what}: {e}"),
            Ok(report) => println!("{what}: {:?}", report.status),
        }
    }
    // The engine's own check, on a QP with one entry beyond the limit.
    let mut qp = small_qp(3);
    qp.q[1][0] = 10.0 * MAX_MAGNITUDE;
    let mut engine = RiccatiQp::<2, 1>::new(qp.dims.clone(), RiccatiSettings::default());
    let mut solution = OcpQpSolution::new(&qp.dims);
    assert!(matches!(engine.solve(&qp, &mut solution), Err(QpError::BadlyScaled { .. })));
    qp.q[1][0] = 0.0;
    qp.ubu[0][0] = 1e300;
    assert!(matches!(engine.solve(&qp, &mut solution), Err(QpError::BadlyScaled { .. })));
    qp.ubu[0][0] = f64::INFINITY;
    engine.solve(&qp, &mut solution).unwrap();
}
