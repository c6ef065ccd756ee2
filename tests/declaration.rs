//! The constraints and costs declared in the model file
//! (`codegen/models/quadrotor.py`): their defaults, the OCP built from them,
//! the setters by name and the errors that name the row.

use kestrel::Model;
use kestrel::ModelError;
use kestrel::nalgebra::SVector;
use kestrel::ocp::{OcpError, SoftPenalty, SoftRow};
use kestrel::sqp::{SolverError, SqpSettings};
use kestrel_app::benchmark::{ConstrainedOcpConfig, ROTOR_ROWS};
use kestrel_app::models::quadrotor::{self, Quadrotor, state};
use kestrel_app::spec::BenchmarkSpec;

fn config() -> ConstrainedOcpConfig {
    ConstrainedOcpConfig::from_spec(&BenchmarkSpec::builtin()).unwrap()
}

fn declared() -> quadrotor::Ocp {
    let c = config();
    quadrotor::Ocp::from_declaration(c.base.horizon, c.base.step, &c.base.params, &Quadrotor::declaration()).unwrap()
}

#[test]
fn the_model_files_defaults_are_the_numbers_of_constrained_toml() {
    let config = config();
    let spec = BenchmarkSpec::builtin();
    // The rotor rows are constant D rows equal to the spec's inverse mixer, hard.
    assert_eq!(Quadrotor::LINEAR_CONSTRAINTS.len(), 4);
    for (i, (row, name)) in Quadrotor::LINEAR_CONSTRAINTS.iter().zip(ROTOR_ROWS).enumerate() {
        assert_eq!(row.name, name);
        assert_eq!(row.c, &[0.0; quadrotor::NX], "{name} does not depend on x");
        let mixer: Vec<f64> = spec.vehicle.inverse_mixer().row(i).iter().copied().collect();
        assert_eq!(row.d, mixer.as_slice(), "{name}");
        assert_eq!((row.lower, row.upper), (0.0, config.f_max), "{name}");
        assert!(row.initial && row.soft.is_none(), "{name}: hard, from stage 0");
    }
    // The tilt row needs a kernel; soft on the lower side, stages 1..N.
    let [tilt] = Quadrotor::CONSTRAINTS else { panic!("one kernel row, got {:?}", Quadrotor::CONSTRAINTS) };
    assert_eq!(tilt.name, "tilt");
    assert_eq!((tilt.lower, tilt.upper), (config.tilt_cos, f64::INFINITY));
    assert!(tilt.terminal && !tilt.initial);
    assert_eq!(tilt.soft, Some(config.tilt_penalty));
    // The floor is a soft bound on pz.
    let [floor] = Quadrotor::STATE_BOUNDS else { panic!("one state bound") };
    assert_eq!((floor.name, floor.index), ("pz", state::PZ));
    assert_eq!((floor.lower, floor.upper), (config.z_min, f64::INFINITY));
    assert_eq!(floor.soft, Some(config.floor_penalty));
    assert!(Quadrotor::INPUT_BOUNDS.is_empty(), "the constrained OCP has no input box");
}

#[test]
fn the_declared_ocp_is_the_constrained_benchmark() {
    let ocp = declared().with_cost(&Quadrotor::COSTS[0]).unwrap();
    let built = config().build().unwrap();
    let n = ocp.horizon();
    assert_eq!(ocp.dims(), built.dims());
    assert_eq!(ocp.dims().ng, 4);
    assert_eq!(ocp.dims().nh, 1);
    assert_eq!(ocp.dims().idxbx, vec![state::PZ]);
    assert_eq!(ocp.general_constraints(), built.general_constraints());
    for k in 0..=n {
        assert_eq!(ocp.soft_penalties(k), built.soft_penalties(k), "stage {k}");
        assert_eq!(ocp.constraint_bounds(k), built.constraint_bounds(k), "stage {k}");
        assert_eq!(ocp.state_bounds(k), built.state_bounds(k), "stage {k}");
        if k < n {
            assert_eq!(ocp.general_bounds(k), built.general_bounds(k), "stage {k}");
            assert_eq!(ocp.input_bounds(k), built.input_bounds(k), "stage {k}");
        }
    }
    // Stage 0: rotor rows bounded, tilt and floor not (x0 is fixed).
    assert_eq!(ocp.general_bounds(0).1[0], config().f_max);
    assert_eq!(ocp.constraint_bounds(0).0[0], f64::NEG_INFINITY);
    assert_eq!(ocp.constraint_bounds(n).0[0], config().tilt_cos, "tilt is terminal");
}

#[test]
fn bounds_and_penalties_are_set_by_name_per_stage() {
    let mut ocp = declared();
    let n = ocp.horizon();
    ocp.set_bounds(3, "rotor2", 0.01, 0.1).unwrap();
    assert_eq!((ocp.general_bounds(3).0[1], ocp.general_bounds(3).1[1]), (0.01, 0.1));
    assert_eq!(ocp.general_bounds(4).1[1], config().f_max, "other stages keep theirs");
    ocp.set_bounds(n, "tilt", 0.9, f64::INFINITY).unwrap();
    assert_eq!(ocp.constraint_bounds(n).0[0], 0.9);
    ocp.set_all_bounds("pz", 0.5, 10.0).unwrap();
    assert_eq!((ocp.state_bounds(n).0[0], ocp.state_bounds(1).1[0]), (0.5, 10.0));
    let penalty = SoftPenalty { l1_lower: 1.0, l2_lower: 2.0, ..SoftPenalty::default() };
    ocp.set_penalty(2, "tilt", penalty).unwrap();
    let dims = ocp.dims().qp_dims();
    let at = |ocp: &quadrotor::Ocp, k: usize, row: SoftRow| {
        ocp.soft_penalties(k)[dims.soft_rows(k).position(|r| r == row).unwrap()]
    };
    assert_eq!(at(&ocp, 2, SoftRow::General(4)), penalty);
    assert_eq!(at(&ocp, 3, SoftRow::General(4)), config().tilt_penalty);
    ocp.set_all_penalties("pz", penalty).unwrap();
    assert_eq!(at(&ocp, n, SoftRow::State(0)), penalty);
}

#[test]
fn bad_names_stages_and_numbers_are_errors_naming_the_row() {
    let mut ocp = declared();
    let n = ocp.horizon();
    let message = |e: OcpError| e.to_string();
    let err = ocp.set_bounds(1, "rotor9", 0.0, 1.0).unwrap_err();
    assert!(matches!(&err, OcpError::UnknownName { name, .. } if name == "rotor9"), "{err:?}");
    assert!(message(err).contains("rotor1"), "the message lists the rows");
    let err = ocp.set_bounds(n, "rotor1", 0.0, 1.0).unwrap_err();
    assert!(matches!(err, OcpError::Stage { field: "rotor1", stage, .. } if stage == n), "{err:?}");
    let err = ocp.set_bounds(0, "pz", 0.0, 1.0).unwrap_err();
    assert!(matches!(err, OcpError::Stage { field: "pz", stage: 0, .. }), "{err:?}");
    let err = ocp.set_bounds(2, "tilt", 1.0, 0.5).unwrap_err();
    assert!(matches!(err, OcpError::Bounds { field: "tilt", .. }), "{err:?}");
    let err = ocp.set_bounds(2, "rotor3", f64::NAN, 0.5).unwrap_err();
    assert!(matches!(err, OcpError::NonFinite { field: "rotor3", .. }), "{err:?}");
    let bad = SoftPenalty { l1_lower: -1.0, ..SoftPenalty::default() };
    let err = ocp.set_penalty(2, "tilt", bad).unwrap_err();
    assert!(matches!(err, OcpError::Invalid { field: "tilt", .. }), "{err:?}");
    let nan = SoftPenalty { l2_upper: f64::NAN, ..SoftPenalty::default() };
    let err = ocp.set_all_penalties("pz", nan).unwrap_err();
    assert!(matches!(err, OcpError::NonFinite { field: "pz", index: 3, .. }), "{err:?}");
    let err = ocp.set_penalty(2, "rotor1", SoftPenalty::default()).unwrap_err();
    assert!(message(err).contains("`rotor1` is not a soft row"));
    let err = ocp.set_penalty(0, "pz", SoftPenalty::default()).unwrap_err();
    assert!(message(err).contains("`pz` is not a soft row at stage 0"));
    let err = ocp.set_penalty(n + 1, "pz", SoftPenalty::default()).unwrap_err();
    assert!(matches!(err, OcpError::Stage { field: "pz", .. }), "{err:?}");
    // Nothing changed by the rejected calls.
    assert_eq!(ocp.general_bounds(2).1[2], config().f_max);
}

#[test]
fn weights_are_set_by_the_declared_output_names() {
    let tracking = &Quadrotor::COSTS[0];
    assert_eq!(tracking.outputs[..3], ["px", "py", "pz"]);
    assert_eq!(tracking.outputs[13..], ["fz", "tx", "ty", "tz"]);
    assert_eq!(tracking.outputs_e, ["px", "py", "pz", "qw", "qx", "qy", "qz"]);
    let mut ocp = declared().with_cost(tracking).unwrap();
    ocp.set_weight("vz", 3.0).unwrap();
    ocp.set_stage_weight(2, "fz", 5.0).unwrap();
    ocp.set_terminal_weight("qz", 7.0).unwrap();
    assert_eq!(ocp.weight(0)[(state::VZ, state::VZ)], 3.0);
    assert_eq!(ocp.weight(2)[(quadrotor::NX, quadrotor::NX)], 5.0);
    assert_eq!(ocp.weight(3)[(quadrotor::NX, quadrotor::NX)], 1.0);
    assert_eq!(ocp.terminal_weight()[(6, 6)], 7.0);
    // The Gauss-Newton blocks follow: h W on the diagonal.
    assert!((ocp.cost_blocks(0).Q[(state::VZ, state::VZ)] - 3.0 * ocp.step(0)).abs() < 1e-15);
    let err = ocp.set_weight("vw", 1.0).unwrap_err();
    assert!(matches!(&err, OcpError::UnknownName { name, .. } if name == "vw"), "{err:?}");
    assert!(ocp.set_terminal_weight("vx", 1.0).is_err(), "vx is no terminal output");
    assert!(matches!(ocp.set_stage_weight(ocp.horizon(), "px", 1.0), Err(OcpError::Stage { .. })));
    assert!(ocp.set_weight("px", -1.0).is_err());
    assert!(ocp.set_weight("px", f64::INFINITY).is_err());
    // Without a declared cost there are no names.
    assert!(matches!(declared().set_weight("px", 1.0), Err(OcpError::UnknownName { .. })));
}

#[test]
fn a_non_finite_constraint_row_is_reported_by_its_name_and_stage() {
    let config = config();
    let ocp = config.build().unwrap();
    let mut solver = quadrotor::Solver::with_riccati(ocp, SqpSettings::default()).unwrap();
    // Finite, but the tilt row 1 - 2 (qx² + qy²) overflows there; at the
    // terminal stage, where no dynamics are evaluated before it.
    let mut x = SVector::<f64, { quadrotor::NX }>::zeros();
    x[state::QW] = 1.0;
    let mut far = x;
    far[state::QX] = 1e200;
    let hover = SVector::from(config.base.hover_input());
    let mut xs = vec![x; config.base.horizon + 1];
    let n = config.base.horizon;
    xs[n] = far;
    solver.set_initial_guess(&xs, &vec![hover; config.base.horizon]).unwrap();
    let err = solver.solve().unwrap_err();
    let SolverError::Model { stage, source: ModelError::NonFiniteRow { row: "tilt", output, .. } } = &err else {
        panic!("expected the tilt row at stage {n}, got {err:?}");
    };
    assert_eq!((*stage, *output), (n, "h"));
    let text = err.to_string();
    assert!(text.contains(&format!("stage {n}")) && text.contains("`tilt`"), "{text}");
    // The solver stays usable.
    solver.set_constant_guess(&x, &SVector::from(config.base.hover_input())).unwrap();
    solver.solve().unwrap();
}

#[test]
fn invalid_declared_defaults_are_typed_errors() {
    use kestrel::model::{BoundRow, Declaration, LinearRow};
    static SHORT: [LinearRow; 1] =
        [LinearRow { name: "short", lower: 0.0, upper: 1.0, initial: true, soft: None, c: &[0.0], d: &[1.0; 4] }];
    static CROSSED: [BoundRow; 1] = [BoundRow { name: "vz", index: state::VZ, lower: 1.0, upper: 0.0, soft: None }];
    static NEGATIVE: [BoundRow; 1] = [BoundRow {
        name: "fz",
        index: 0,
        lower: 0.0,
        upper: 1.0,
        soft: Some(SoftPenalty { l1_lower: -1.0, l1_upper: 0.0, l2_lower: 0.0, l2_upper: 0.0 }),
    }];
    let c = config();
    let build =
        |decl: Declaration| quadrotor::Ocp::from_declaration(c.base.horizon, c.base.step, &c.base.params, &decl);
    let err = build(Declaration { linear: &SHORT, ..Declaration::default() }).unwrap_err();
    assert!(err.to_string().contains("row `short`"), "{err}");
    let err = build(Declaration { state_bounds: &CROSSED, ..Declaration::default() }).unwrap_err();
    assert!(matches!(err, OcpError::Bounds { field: "vz", .. }), "{err:?}");
    let err = build(Declaration { input_bounds: &NEGATIVE, ..Declaration::default() }).unwrap_err();
    assert!(matches!(&err, OcpError::Invalid { field: "fz", reason } if reason.contains("-1")), "{err:?}");
}
