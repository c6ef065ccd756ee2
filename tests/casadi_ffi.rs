//! The FFI layer over the generated C: the bindings match the manifests,
//! every misuse is reported as the right `ModelError` (and leaves the
//! kernels usable), and instances are independent across threads.

mod common;

use std::path::PathBuf;

use kestrel::model::{Kernel, StepSensitivities, vector_from_slice};
use kestrel::nalgebra::SVector;
use kestrel::{Kernels, Model, ModelError};
use kestrel_app::models::cartpole::{self, Cartpole};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use rand::Rng;
use serde_json::Value;

const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<quadrotor::Kernels>();
    assert_send::<cartpole::Kernels>();
};

fn manifest(model: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("generated").join(model).join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn strings(v: &Value) -> Vec<&str> {
    v.as_array().expect("array").iter().map(|s| s.as_str().expect("string")).collect()
}

fn manifest_matches_bindings<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    consts: (usize, usize, usize),
) {
    let json = manifest(M::NAME);
    assert_eq!(json["name"], M::NAME);
    assert_eq!(json["schema"], "kestrel-model/2");
    let dims = (json["nx"].as_u64().unwrap(), json["nu"].as_u64().unwrap(), json["np"].as_u64().unwrap());
    let dims = (dims.0 as usize, dims.1 as usize, dims.2 as usize);
    assert_eq!(dims, (NX, NU, NP), "manifest dimensions vs Model type");
    assert_eq!(dims, consts, "manifest dimensions vs module NX/NU/NP");
    assert_eq!(strings(&json["states"]), M::STATE_NAMES);
    assert_eq!(strings(&json["inputs"]), M::INPUT_NAMES);
    let params = json["parameters"].as_array().expect("parameters");
    let names: Vec<&str> = params.iter().map(|p| p["name"].as_str().expect("name")).collect();
    let defaults: Vec<u64> = params.iter().map(|p| p["default"].as_f64().expect("default").to_bits()).collect();
    assert_eq!(names, M::PARAMETER_NAMES);
    assert_eq!(defaults, M::DEFAULT_PARAMETERS.map(f64::to_bits), "defaults must be bit-identical");
    assert_eq!(M::default_parameters().as_slice(), M::DEFAULT_PARAMETERS);
    assert_eq!(json["source_sha256"], M::SOURCE_SHA256);

    let defs = M::KERNELS;
    let functions = json["functions"].as_array().expect("functions");
    // The four dynamics kernels, and the path constraints' one when the
    // model declares rows that need it (their names, bounds, stages and
    // penalties as listed); the linear rows as constant coefficients.
    let rows = json["constraints"].as_array().expect("constraints");
    let (linear, kernel): (Vec<&Value>, Vec<&Value>) = rows.iter().partition(|r| !r["c"].is_null());
    assert_eq!(kernel.len(), M::CONSTRAINTS.len());
    assert_eq!(linear.len(), M::LINEAR_CONSTRAINTS.len());
    let bits = |v: &Value, none: f64| v.as_f64().unwrap_or(none).to_bits();
    let penalty = |v: &Value| {
        (!v.is_null()).then(|| ["l1_lower", "l1_upper", "l2_lower", "l2_upper"].map(|k| v[k].as_f64().unwrap()))
    };
    let of = |p: Option<kestrel::ocp::SoftPenalty>| p.map(|p| [p.l1_lower, p.l1_upper, p.l2_lower, p.l2_upper]);
    for (listed, row) in kernel.iter().zip(M::CONSTRAINTS) {
        assert_eq!(listed["name"], row.name);
        assert_eq!(bits(&listed["lower"], f64::NEG_INFINITY), row.lower.to_bits());
        assert_eq!(bits(&listed["upper"], f64::INFINITY), row.upper.to_bits());
        assert_eq!((&listed["terminal"], &listed["initial"]), (&Value::from(row.terminal), &Value::from(row.initial)));
        assert_eq!(penalty(&listed["soft"]), of(row.soft));
    }
    let floats = |v: &Value| v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap().to_bits()).collect::<Vec<_>>();
    for (listed, row) in linear.iter().zip(M::LINEAR_CONSTRAINTS) {
        assert_eq!(listed["name"], row.name);
        assert_eq!(bits(&listed["lower"], f64::NEG_INFINITY), row.lower.to_bits());
        assert_eq!(bits(&listed["upper"], f64::INFINITY), row.upper.to_bits());
        assert_eq!(listed["initial"], row.initial);
        assert_eq!(listed["terminal"], false, "a linear row is never terminal");
        assert_eq!(penalty(&listed["soft"]), of(row.soft));
        assert_eq!(floats(&listed["c"]), row.c.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        assert_eq!(floats(&listed["d"]), row.d.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    }
    for (key, bounds, names) in
        [("state_bounds", M::STATE_BOUNDS, &M::STATE_NAMES[..]), ("input_bounds", M::INPUT_BOUNDS, &M::INPUT_NAMES[..])]
    {
        let listed = json[key].as_array().expect(key);
        assert_eq!(listed.len(), bounds.len(), "{key}");
        for (listed, b) in listed.iter().zip(bounds) {
            assert_eq!((listed["name"].as_str().unwrap(), names[b.index]), (b.name, b.name));
            assert_eq!(bits(&listed["lower"], f64::NEG_INFINITY), b.lower.to_bits());
            assert_eq!(bits(&listed["upper"], f64::INFINITY), b.upper.to_bits());
            assert_eq!(penalty(&listed["soft"]), of(b.soft));
        }
    }
    let mut kernels: Vec<(String, kestrel::casadi::FunctionDef)> =
        [("ode", defs.ode), ("ode_jac", defs.ode_jac), ("rk4", defs.rk4), ("rk4_sens", defs.rk4_sens)]
            .map(|(kind, def)| (kind.to_string(), def))
            .into();
    kernels.extend(M::CONSTRAINT_KERNEL.map(|def| ("h_jac".to_string(), def)));
    kernels.extend(M::DYNAMICS_HESSIAN.map(|def| ("rk4_hess".to_string(), def)));
    kernels.extend(M::CONSTRAINT_HESSIAN.map(|def| ("h_hess".to_string(), def)));
    kernels.extend(M::PARAMETER_SENSITIVITY.map(|def| ("rk4_psens".to_string(), def)));
    assert!(M::PARAMETER_SENSITIVITY.is_some(), "every generated model has dx+/dp");
    assert_eq!(M::CONSTRAINT_KERNEL.is_some(), !M::CONSTRAINTS.is_empty());
    assert_eq!(M::CONSTRAINT_HESSIAN.is_some(), !M::CONSTRAINTS.is_empty());
    // The declared costs, as listed, with the kernels of their nonlinear terms.
    let costs = json["costs"].as_array().expect("costs");
    assert_eq!(costs.len(), M::COSTS.len());
    for (listed, cost) in costs.iter().zip(M::COSTS) {
        assert_eq!(listed["name"], cost.name);
        assert_eq!(listed["ny"].as_u64().unwrap() as usize, cost.ny);
        assert_eq!(listed["ny_e"].as_u64().unwrap() as usize, cost.ny_e);
        assert_eq!(listed["vx"].is_null(), cost.vx.is_none());
        assert_eq!(listed["vx_e"].is_null(), cost.vx_e.is_none());
        let matrix = |m: Option<&[f64]>| m.map(<[f64]>::to_vec).unwrap_or_default();
        let listed_matrix =
            |key: &str| listed[key].as_array().map(|a| a.iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>());
        assert_eq!(listed_matrix("vx").unwrap_or_default(), matrix(cost.vx));
        assert_eq!(listed_matrix("vu").unwrap_or_default(), matrix(cost.vu));
        assert_eq!(listed_matrix("vx_e").unwrap_or_default(), matrix(cost.vx_e));
        assert_eq!(strings(&listed["outputs"]), cost.outputs);
        assert_eq!(strings(&listed["outputs_e"]), cost.outputs_e);
        let stem = format!("cost_{}", cost.name);
        let (stage, terminal) = match cost.kind {
            kestrel::CostKind::General => ("l", "l_e"),
            kestrel::CostKind::LeastSquares => ("y_jac", "y_e_jac"),
        };
        kernels.extend(cost.stage.map(|def| (format!("{stem}_{stage}"), def)));
        kernels.extend(cost.terminal_kernel.map(|def| (format!("{stem}_{terminal}"), def)));
        kernels.extend(cost.stage_hessian.map(|def| (format!("{stem}_y_hess"), def)));
        kernels.extend(cost.terminal_hessian.map(|def| (format!("{stem}_y_e_hess"), def)));
    }
    assert_eq!(functions.len(), kernels.len());
    for (kind, def) in kernels {
        let f = functions.iter().find(|f| f["kind"] == kind).unwrap_or_else(|| panic!("no `{kind}` in manifest"));
        assert_eq!(f["symbol"], def.symbol());
        assert_eq!(def.symbol(), format!("{}_{kind}", M::NAME));
        for (key, ports) in [("inputs", def.inputs()), ("outputs", def.outputs())] {
            let listed = f[key].as_array().expect("ports");
            assert_eq!(listed.len(), ports.len(), "{kind} {key}");
            for (j, port) in listed.iter().zip(ports) {
                assert_eq!(j["name"], port.name, "{kind} {key}");
                assert_eq!(j["rows"].as_u64().unwrap() as usize, port.rows, "{kind} {key} {}", port.name);
                assert_eq!(j["cols"].as_u64().unwrap() as usize, port.cols, "{kind} {key} {}", port.name);
            }
        }
    }
    // The port layout every model shares.
    let shapes = |ports: &[kestrel::casadi::PortShape]| ports.iter().map(|p| (p.name, p.len())).collect::<Vec<_>>();
    let xup = [("x", NX), ("u", NU), ("p", NP)];
    assert_eq!(shapes(defs.ode.inputs()), xup);
    assert_eq!(shapes(defs.ode.outputs()), [("xdot", NX)]);
    assert_eq!(shapes(defs.ode_jac.inputs()), xup);
    assert_eq!(shapes(defs.ode_jac.outputs()), [("xdot", NX), ("dfdx", NX * NX), ("dfdu", NX * NU)]);
    let xuph = [("x", NX), ("u", NU), ("p", NP), ("h", 1)];
    assert_eq!(shapes(defs.rk4.inputs()), xuph);
    assert_eq!(shapes(defs.rk4.outputs()), [("x_next", NX)]);
    assert_eq!(shapes(defs.rk4_sens.inputs()), xuph);
    assert_eq!(shapes(defs.rk4_sens.outputs()), [("x_next", NX), ("a", NX * NX), ("b", NX * NU)]);
    // The compiled functions agree (checked against the C sparsity by `new`).
    Kernels::<M, NX, NU, NP>::new().expect("compiled kernels match the manifest");
}

#[test]
fn quadrotor_bindings_match_the_manifest() {
    manifest_matches_bindings::<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>((
        quadrotor::NX,
        quadrotor::NU,
        quadrotor::NP,
    ));
    use quadrotor::{input, param, state};
    #[rustfmt::skip]
    let states = [state::PX, state::PY, state::PZ, state::VX, state::VY, state::VZ, state::QW, state::QX,
        state::QY, state::QZ, state::WX, state::WY, state::WZ];
    assert_eq!(states, core::array::from_fn(|i| i));
    assert_eq!([input::FZ, input::TX, input::TY, input::TZ], [0, 1, 2, 3]);
    #[rustfmt::skip]
    let params = [param::MASS, param::IXX, param::IYY, param::IZZ, param::GRAVITY, param::FEXT_X,
        param::FEXT_Y, param::FEXT_Z];
    assert_eq!(params, core::array::from_fn(|i| i));
    assert_eq!(Quadrotor::STATE_NAMES[state::QW], "qw");
    assert_eq!(Quadrotor::PARAMETER_NAMES[param::GRAVITY], "gravity");
}

#[test]
fn cartpole_bindings_match_the_manifest() {
    manifest_matches_bindings::<Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>((
        cartpole::NX,
        cartpole::NU,
        cartpole::NP,
    ));
    use cartpole::{input, param, state};
    assert_eq!([state::POS, state::THETA, state::VEL, state::OMEGA], [0, 1, 2, 3]);
    assert_eq!(input::FORCE, 0);
    assert_eq!([param::MASS_CART, param::MASS_POLE, param::LENGTH, param::GRAVITY], [0, 1, 2, 3]);
}

/// A fixed good point and the bits of every kernel output there, to check
/// that errors leave the kernels working and unchanged.
struct Probe {
    x: common::QuadX,
    u: common::QuadU,
    p: common::QuadP,
    h: f64,
    bits: Vec<u64>,
}

/// Every output of the four typed kernels at one point, as bits.
fn all_outputs(
    k: &mut quadrotor::Kernels,
    x: &common::QuadX,
    u: &common::QuadU,
    p: &common::QuadP,
    h: f64,
) -> Vec<u64> {
    let ode = k.ode(x, u, p).expect("ode");
    let jac = k.ode_jacobians(x, u, p).expect("ode_jacobians");
    let step = k.rk4(x, u, p, h).expect("rk4");
    let sens = k.rk4_sensitivities(x, u, p, h).expect("rk4_sensitivities");
    let mut into = StepSensitivities::default();
    k.rk4_sensitivities_into(x, u, p, h, &mut into).expect("rk4_sensitivities_into");
    assert_eq!(sens, into, "rk4_sensitivities and rk4_sensitivities_into differ");
    [ode.as_slice(), jac.xdot.as_slice(), jac.dfdx.as_slice(), jac.dfdu.as_slice(), step.as_slice()]
        .into_iter()
        .chain([sens.x_next.as_slice(), sens.a.as_slice(), sens.b.as_slice()])
        .flatten()
        .map(|v| v.to_bits())
        .collect()
}

impl Probe {
    fn new(k: &mut quadrotor::Kernels) -> Self {
        let mut rng = common::rng(0xFF_0001);
        let x = common::random_quadrotor_state(&mut rng);
        let u = common::random_quadrotor_input(&mut rng, common::Vehicle::get());
        let p = common::random_quadrotor_parameters(&mut rng);
        let h = 0.05;
        let bits = all_outputs(k, &x, &u, &p, h);
        Self { x, u, p, h, bits }
    }

    /// Panics unless a good evaluation still gives the original bits.
    fn still_good(&self, k: &mut quadrotor::Kernels, after: &str) {
        assert!(all_outputs(k, &self.x, &self.u, &self.p, self.h) == self.bits, "after {after}: outputs changed");
    }
}

#[test]
fn eval_raw_checks_lengths_and_counts() {
    let mut k = quadrotor::Kernels::new().expect("kernels");
    let probe = Probe::new(&mut k);
    let (x, u, p, h) = (probe.x, probe.u, probe.p, [probe.h]);
    let (x, u, p) = (x.as_slice(), u.as_slice(), p.as_slice());

    // A good raw call equals the typed one.
    let mut xdot = [0.0; 13];
    k.eval_raw(Kernel::Ode, &[x, u, p], &mut [&mut xdot]).expect("eval_raw ode");
    assert_eq!(xdot.map(f64::to_bits).as_slice(), &probe.bits[..13]);
    let mut x_next = [0.0; 13];
    k.eval_raw(Kernel::Rk4, &[x, u, p, &h], &mut [&mut x_next]).expect("eval_raw rk4");
    assert_eq!(x_next.map(f64::to_bits).as_slice(), &probe.bits[13 + 13 + 169 + 52..][..13]);

    let long_x = [x, &[0.0]].concat();
    let dim = |what, expected, got| ModelError::Dimension { what, expected, got };
    // (case, kernel, inputs, output lengths, expected error)
    let cases: Vec<RawCase<'_>> = vec![
        ("short x", Kernel::Ode, vec![&x[..12], u, p], vec![13], dim("x", 13, 12)),
        ("long x", Kernel::Ode, vec![&long_x, u, p], vec![13], dim("x", 13, 14)),
        ("short u", Kernel::OdeJac, vec![x, &u[..3], p], vec![13, 169, 52], dim("u", 4, 3)),
        ("empty p", Kernel::Rk4, vec![x, u, &[], &h], vec![13], dim("p", quadrotor::NP, 0)),
        ("two h", Kernel::Rk4Sens, vec![x, u, p, &[0.05, 0.05]], vec![13, 169, 52], dim("h", 1, 2)),
        ("short xdot", Kernel::Ode, vec![x, u, p], vec![12], dim("xdot", 13, 12)),
        ("short dfdu", Kernel::OdeJac, vec![x, u, p], vec![13, 169, 13], dim("dfdu", 52, 13)),
        ("long b", Kernel::Rk4Sens, vec![x, u, p, &h], vec![13, 169, 53], dim("b", 52, 53)),
        (
            "missing h",
            Kernel::Rk4,
            vec![x, u, p],
            vec![13],
            ModelError::Arity { function: "quadrotor_rk4", expected: (4, 1), got: (3, 1) },
        ),
        (
            "extra input",
            Kernel::Ode,
            vec![x, u, p, &h],
            vec![13],
            ModelError::Arity { function: "quadrotor_ode", expected: (3, 1), got: (4, 1) },
        ),
        (
            "no inputs",
            Kernel::OdeJac,
            vec![],
            vec![13, 169, 52],
            ModelError::Arity { function: "quadrotor_ode_jac", expected: (3, 3), got: (0, 3) },
        ),
        (
            "one output of three",
            Kernel::Rk4Sens,
            vec![x, u, p, &h],
            vec![13],
            ModelError::Arity { function: "quadrotor_rk4_sens", expected: (4, 3), got: (4, 1) },
        ),
    ];
    for (name, kernel, inputs, output_lens, expected) in cases {
        let mut buffers: Vec<Vec<f64>> = output_lens.iter().map(|&n| vec![f64::NAN; n]).collect();
        let mut outputs: Vec<&mut [f64]> = buffers.iter_mut().map(Vec::as_mut_slice).collect();
        let got = k.eval_raw(kernel, &inputs, &mut outputs);
        println!("{name}: {}", got.as_ref().map_or_else(ToString::to_string, |()| "Ok".into()));
        assert_eq!(got, Err(expected), "{name}");
        assert!(buffers.iter().flatten().all(|v| v.is_nan()), "{name}: outputs were written although the call failed");
        probe.still_good(&mut k, name);
    }
}

/// A misuse of `eval_raw`: name, kernel, inputs, output lengths, error.
type RawCase<'a> = (&'static str, Kernel, Vec<&'a [f64]>, Vec<usize>, ModelError);

/// The typed kernels of the quadrotor, each as one call on `(x, u, p, h)`.
type Call = fn(&mut quadrotor::Kernels, &common::QuadX, &common::QuadU, &common::QuadP, f64) -> Result<(), ModelError>;

const TYPED: [(&str, Call); 5] = [
    ("ode", |k, x, u, p, _| k.ode(x, u, p).map(drop)),
    ("ode_jacobians", |k, x, u, p, _| k.ode_jacobians(x, u, p).map(drop)),
    ("rk4", |k, x, u, p, h| k.rk4(x, u, p, h).map(drop)),
    ("rk4_sensitivities", |k, x, u, p, h| k.rk4_sensitivities(x, u, p, h).map(drop)),
    ("rk4_sensitivities_into", |k, x, u, p, h| k.rk4_sensitivities_into(x, u, p, h, &mut StepSensitivities::default())),
];

fn assert_non_finite(got: Result<(), ModelError>, what: &str, index: usize, value: f64, context: &str) {
    match got {
        Err(ModelError::NonFinite { what: w, index: i, value: v })
            if w == what && i == index && (v.to_bits() == value.to_bits() || (v.is_nan() && value.is_nan())) => {}
        other => {
            panic!("{context}: expected NonFinite {{ what: {what:?}, index: {index}, value: {value} }}, got {other:?}")
        }
    }
}

#[test]
fn non_finite_inputs_are_named_with_their_index() {
    let mut k = quadrotor::Kernels::new().expect("kernels");
    let probe = Probe::new(&mut k);
    let mut count = 0;
    for (name, call) in TYPED {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for i in 0..13 {
                let mut x = probe.x;
                x[i] = bad;
                assert_non_finite(call(&mut k, &x, &probe.u, &probe.p, probe.h), "x", i, bad, name);
                count += 1;
            }
            for i in 0..4 {
                let mut u = probe.u;
                u[i] = bad;
                assert_non_finite(call(&mut k, &probe.x, &u, &probe.p, probe.h), "u", i, bad, name);
                count += 1;
            }
            for i in 0..8 {
                let mut p = probe.p;
                p[i] = bad;
                assert_non_finite(call(&mut k, &probe.x, &probe.u, &p, probe.h), "p", i, bad, name);
                count += 1;
            }
            probe.still_good(&mut k, name);
        }
        // The first offending entry is reported.
        let mut x = probe.x;
        x[9] = f64::INFINITY;
        x[4] = f64::NAN;
        assert_non_finite(call(&mut k, &x, &probe.u, &probe.p, probe.h), "x", 4, f64::NAN, name);
        probe.still_good(&mut k, name);
    }
    println!("{count} non-finite inputs rejected");
}

#[test]
fn bad_step_lengths_are_rejected() {
    let mut k = quadrotor::Kernels::new().expect("kernels");
    let probe = Probe::new(&mut k);
    for (name, call) in &TYPED[2..] {
        for h in [0.0, -0.0, -0.05, -f64::MIN_POSITIVE, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            match call(&mut k, &probe.x, &probe.u, &probe.p, h) {
                Err(ModelError::Step(got)) if got.to_bits() == h.to_bits() || (got.is_nan() && h.is_nan()) => {}
                other => panic!("{name} with h = {h}: expected Step({h}), got {other:?}"),
            }
            probe.still_good(&mut k, &format!("{name} with h = {h}"));
        }
        // The smallest positive steps are steps.
        call(&mut k, &probe.x, &probe.u, &probe.p, f64::MIN_POSITIVE).expect("tiny step");
    }
    // Inputs are checked before the step.
    let mut x = probe.x;
    x[0] = f64::NAN;
    assert_non_finite(TYPED[2].1(&mut k, &x, &probe.u, &probe.p, -1.0), "x", 0, f64::NAN, "rk4");
}

#[test]
fn non_finite_outputs_are_errors_too() {
    let mut k = quadrotor::Kernels::new().expect("kernels");
    let probe = Probe::new(&mut k);
    // Zero mass: fz / m is 0 / 0.
    let mut p = probe.p;
    p[quadrotor::param::MASS] = 0.0;
    let u = common::QuadU::zeros();
    let expect = [
        ("ode", "quadrotor_ode", "xdot"),
        ("ode_jacobians", "quadrotor_ode_jac", "xdot"),
        ("rk4", "quadrotor_rk4", "x_next"),
        ("rk4_sensitivities", "quadrotor_rk4_sens", "x_next"),
        ("rk4_sensitivities_into", "quadrotor_rk4_sens", "x_next"),
    ];
    for ((name, call), (_, function, output)) in TYPED.iter().zip(expect) {
        let got = call(&mut k, &probe.x, &u, &p, probe.h);
        println!("{name} with zero mass: {got:?}");
        assert_eq!(got, Err(ModelError::NonFiniteOutput { function, output }), "{name}");
        probe.still_good(&mut k, name);
    }
}

#[test]
fn vector_from_slice_checks_the_length() {
    let values: Vec<f64> = (0..14).map(f64::from).collect();
    let v: SVector<f64, 13> = vector_from_slice("x", &values[..13]).expect("13 entries");
    assert_eq!(v.as_slice(), &values[..13]);
    let v1: SVector<f64, 1> = vector_from_slice("h", &[0.5]).expect("1 entry");
    assert_eq!(v1[0], 0.5);
    for len in [0, 1, 12, 14] {
        let got = vector_from_slice::<13>("x", &values[..len]);
        assert_eq!(got, Err(ModelError::Dimension { what: "x", expected: 13, got: len }), "length {len}");
    }
    assert_eq!(
        vector_from_slice::<4>("u", &values[..5]),
        Err(ModelError::Dimension { what: "u", expected: 4, got: 5 })
    );
    // A good evaluation after the errors, with a vector built this way.
    let mut k = quadrotor::Kernels::new().expect("kernels");
    let mut x = vector_from_slice::<13>("x", &values[..13]).expect("x");
    x.fixed_rows_mut::<4>(quadrotor::state::QW).normalize_mut();
    let u = vector_from_slice::<4>("u", &[0.3, 0.0, 0.0, 0.0]).expect("u");
    k.rk4(&x, &u, &Quadrotor::default_parameters(), 0.05).expect("good rk4");
}

/// The points of one thread, and every output bit of the four kernels there.
fn run(k: &mut quadrotor::Kernels, seed: u64, n: usize) -> Vec<u64> {
    let mut rng = common::rng(seed);
    let vehicle = common::Vehicle::get();
    let mut bits = Vec::new();
    for _ in 0..n {
        let x = common::random_quadrotor_state(&mut rng);
        let u = common::random_quadrotor_input(&mut rng, vehicle);
        let p = common::random_quadrotor_parameters(&mut rng);
        let h = rng.random_range(0.001..0.1);
        bits.extend(all_outputs(k, &x, &u, &p, h));
    }
    bits
}

#[test]
fn instances_on_two_threads_match_a_single_threaded_run() {
    const N: usize = 5000;
    let (seed_a, seed_b) = (0xAB_0001, 0xAB_0002);
    let mut single = quadrotor::Kernels::new().expect("kernels");
    let (want_a, want_b) = (run(&mut single, seed_a, N), run(&mut single, seed_b, N));
    assert_ne!(want_a, want_b);

    // Created here, moved into the threads (Send at run time too).
    let (mut ka, mut kb) = (quadrotor::Kernels::new().expect("kernels"), quadrotor::Kernels::new().expect("kernels"));
    let (got_a, got_b) = std::thread::scope(|s| {
        let a = s.spawn(move || run(&mut ka, seed_a, N));
        let b = s.spawn(move || run(&mut kb, seed_b, N));
        (a.join().expect("thread a"), b.join().expect("thread b"))
    });
    println!("two threads x {N} points x {} outputs each: bit-identical", want_a.len() / N);
    assert!(got_a == want_a, "thread a differs from the single-threaded run");
    assert!(got_b == want_b, "thread b differs from the single-threaded run");

    // And the cart-pole: the two models' C code side by side.
    let (mut kq, mut kc) = (quadrotor::Kernels::new().expect("kernels"), cartpole::Kernels::new().expect("kernels"));
    let mut serial = cartpole::Kernels::new().expect("kernels");
    let cart = |k: &mut cartpole::Kernels| {
        let mut rng = common::rng(0xAB_0003);
        (0..N)
            .flat_map(|_| {
                let x = common::random_cartpole_state(&mut rng);
                let u = common::random_cartpole_input(&mut rng);
                let p = common::random_cartpole_parameters(&mut rng);
                let s = k.rk4_sensitivities(&x, &u, &p, 0.02).expect("rk4_sensitivities");
                s.x_next.iter().chain(s.a.iter()).chain(s.b.iter()).map(|v| v.to_bits()).collect::<Vec<_>>()
            })
            .collect::<Vec<u64>>()
    };
    let want_c = cart(&mut serial);
    let (got_q, got_c) = std::thread::scope(|s| {
        let q = s.spawn(move || run(&mut kq, seed_a, N));
        let c = s.spawn(move || cart(&mut kc));
        (q.join().expect("quadrotor thread"), c.join().expect("cartpole thread"))
    });
    assert!(got_q == want_a, "quadrotor thread differs");
    assert!(got_c == want_c, "cartpole thread differs");
}
