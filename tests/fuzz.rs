//! Seeded fuzzing on stable Rust: random and structurally valid but extreme
//! input into the parsers, the OCP setters, the solver and the QP engine.
//! Every case must end in a typed error or an answer with finite numbers,
//! never a panic, an abort or a hang (each solve is bounded by iteration
//! limits). CI runs the default counts in seconds; set `KESTREL_FUZZ_CASES`
//! (e.g. 100000) for a longer local run.

use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::{RiccatiQp, RiccatiSettings};
use kestrel::qp::{OcpQp, OcpQpSolution, QpDims, QpSolver, SoftRows};
use kestrel::sqp::SqpSettings;
use kestrel_app::benchmark::QuadrotorOcpConfig;
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor;
use kestrel_app::sim::scenario::ScenarioFile;
use kestrel_app::spec::BenchmarkSpec;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::Value;

/// Cases per test: `KESTREL_FUZZ_CASES`, else `default`.
fn cases(default: usize) -> usize {
    std::env::var("KESTREL_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Numbers a careless or hostile file holds.
fn extreme(rng: &mut StdRng) -> f64 {
    const VALUES: [f64; 14] =
        [0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 1e20, -1e20, 1e308, -1e308, f64::MAX, f64::MIN, f64::EPSILON, 0.5];
    if rng.random_bool(0.7) { VALUES[rng.random_range(0..VALUES.len())] } else { rng.random_range(-1e3..1e3) }
}

fn reference_instance() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/benchmark/reference/circle_t4.00_offset.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Mutates one random number, array or key of `v`.
fn mutate(v: &mut Value, rng: &mut StdRng) {
    match v {
        Value::Number(_) => *v = serde_json::Number::from_f64(extreme(rng)).map_or(Value::Null, Value::Number),
        Value::Array(items) if !items.is_empty() => match rng.random_range(0..4) {
            0 => {
                items.pop();
            }
            1 => items.push(items[0].clone()),
            _ => {
                let i = rng.random_range(0..items.len());
                mutate(&mut items[i], rng);
            }
        },
        Value::Object(map) if !map.is_empty() => {
            let keys: Vec<String> = map.keys().cloned().collect();
            let key = &keys[rng.random_range(0..keys.len())];
            match rng.random_range(0..8) {
                0 => {
                    map.remove(key);
                }
                1 => {
                    map.insert(format!("{key}_typo"), Value::from(1.0));
                }
                2 => {
                    map.insert(key.clone(), Value::from("text"));
                }
                _ => mutate(map.get_mut(key).unwrap(), rng),
            }
        }
        _ => *v = Value::from(extreme(rng)),
    }
}

#[test]
fn random_bytes_never_panic_the_parsers() {
    let mut rng = StdRng::seed_from_u64(0xF0_0001);
    let alphabet = b"{}[]\":,.-+0123456789eE \n\tabcxyz=#_\\";
    for _ in 0..cases(3000) {
        let len = rng.random_range(0..200);
        let bytes: Vec<u8> = (0..len)
            .map(|_| if rng.random_bool(0.8) { alphabet[rng.random_range(0..alphabet.len())] } else { rng.random() })
            .collect();
        let text = String::from_utf8_lossy(&bytes);
        let _ = Instance::parse(&text, "fuzz");
        let _ = ScenarioFile::parse(&text, "fuzz", None);
        let _ = BenchmarkSpec::from_toml_str(&text, "fuzz");
    }
}

#[test]
fn extreme_instances_give_an_error_or_a_finite_solution() {
    let mut rng = StdRng::seed_from_u64(0xF0_0002);
    let spec = BenchmarkSpec::builtin();
    let reference = reference_instance();
    let (mut solved, mut rejected) = (0, 0);
    for _ in 0..cases(150) {
        let mut value = reference.clone();
        for _ in 0..rng.random_range(1..4) {
            mutate(&mut value, &mut rng);
        }
        let Ok(instance) = Instance::parse(&value.to_string(), "fuzz") else {
            rejected += 1;
            continue;
        };
        let built = QuadrotorOcpConfig::from_spec(&spec).with_instance(&instance).and_then(|config| {
            let mut ocp = config.build()?;
            instance.apply(&mut ocp)?;
            Ok((config, ocp))
        });
        let Ok((config, ocp)) = built else {
            rejected += 1;
            continue;
        };
        let settings = SqpSettings { max_iter: 10, ..SqpSettings::default() };
        let mut solver = quadrotor::Solver::with_riccati(ocp, settings).unwrap();
        let mut guess = SVector::<f64, 13>::zeros();
        guess[quadrotor::state::QW] = 1.0;
        let hover = SVector::from(config.hover_input());
        if solver.set_constant_guess(&guess, &hover).is_err() {
            rejected += 1;
            continue;
        }
        match solver.solve() {
            Ok(_) => {
                solved += 1;
                let finite = solver.states().iter().chain(solver.states()).all(|x| x.iter().all(|v| v.is_finite()));
                assert!(finite && solver.inputs().iter().all(|u| u.iter().all(|v| v.is_finite())));
            }
            Err(e) => {
                rejected += 1;
                assert!(!e.to_string().is_empty());
            }
        }
    }
    println!("{solved} solved, {rejected} rejected");
    assert!(solved > 0 && rejected > 0, "the mutations must reach both outcomes");
}

#[test]
fn random_scenario_files_give_an_error_or_a_scenario() {
    let mut rng = StdRng::seed_from_u64(0xF0_0003);
    let keys = ["name", "trajectory", "plant", "solver", "duration", "spec", "nonsense"];
    let values =
        ["\"line\"", "\"circle\"", "\"physics\"", "\"sqp\"", "1e300", "-1", "0", "\"../../x\"", "[1, 2]", "nan"];
    for _ in 0..cases(2000) {
        let mut text = String::new();
        for _ in 0..rng.random_range(0..6) {
            let key = keys[rng.random_range(0..keys.len())];
            let value = values[rng.random_range(0..values.len())];
            text += &format!("{key} = {value}\n");
        }
        if rng.random_bool(0.3) {
            let kinds = ["none", "constant", "gust", "hurricane"];
            text += &format!(
                "[disturbance]\nkind = \"{}\"\nfraction = {}\nstart = {}\n",
                kinds[rng.random_range(0..kinds.len())],
                extreme(&mut rng),
                extreme(&mut rng)
            );
        }
        let _ = ScenarioFile::parse(&text, "fuzz", None);
    }
}

#[test]
fn random_setter_sequences_leave_the_solver_usable() {
    let mut rng = StdRng::seed_from_u64(0xF0_0004);
    let config = QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin());
    let mut solver = quadrotor::Solver::with_riccati(config.build().unwrap(), SqpSettings::default()).unwrap();
    let mut hover_state = SVector::<f64, 13>::zeros();
    hover_state[quadrotor::state::QW] = 1.0;
    let hover = SVector::from(config.hover_input());
    let n = config.horizon;
    let random_vec = |rng: &mut StdRng, len: usize| -> Vec<f64> {
        let len = if rng.random_bool(0.8) { len } else { rng.random_range(0..2 * len + 2) };
        (0..len).map(|_| extreme(rng)).collect()
    };
    for case in 0..cases(2000) {
        let ocp = solver.ocp_mut();
        let k = if rng.random_bool(0.9) { rng.random_range(0..n) } else { rng.random_range(0..usize::MAX) };
        let _ = match rng.random_range(0..9) {
            0 => ocp.set_yref(k, &random_vec(&mut rng, 17)),
            1 => ocp.set_yref_e(&random_vec(&mut rng, 7)),
            2 => ocp.set_x0(&random_vec(&mut rng, 13)),
            3 => ocp.set_weight_diag(&random_vec(&mut rng, 17)),
            4 => ocp.set_terminal_weight_diag(&random_vec(&mut rng, 7)),
            5 => ocp.set_input_bounds(k, &random_vec(&mut rng, 4), &random_vec(&mut rng, 4)),
            6 => ocp.set_parameters(k, &random_vec(&mut rng, 8)),
            7 => ocp.set_stage_cost(rng.random_range(0..20), &random_vec(&mut rng, 13), &[], &[]),
            _ => ocp.set_general_bounds(k, &random_vec(&mut rng, 0), &random_vec(&mut rng, 0)),
        };
        if case % 50 == 0 {
            // Whatever the data became, a solve is an error or finite.
            let _ = solver.set_constant_guess(&hover_state, &hover);
            if solver.solve().is_ok() {
                assert!(solver.states().iter().all(|x| x.iter().all(|v| v.is_finite())));
            }
        }
    }
    // And after all that, fresh data still solves as a fresh solver does.
    let mut fresh = quadrotor::Solver::with_riccati(config.build().unwrap(), SqpSettings::default()).unwrap();
    let mut reused = solver;
    for s in [&mut fresh, &mut reused] {
        let ocp = config.build().unwrap();
        *s.ocp_mut() = ocp;
        s.set_constant_guess(&hover_state, &hover).unwrap();
        s.ocp_mut().set_x0(hover_state.as_slice()).unwrap();
    }
    fresh.solve().unwrap();
    reused.solve().unwrap();
    assert_eq!(fresh.inputs(), reused.inputs());
}

#[test]
fn extreme_qps_give_an_error_or_a_finite_solution() {
    let mut rng = StdRng::seed_from_u64(0xF0_0005);
    // Soft state bounds and a soft general row, so the penalties and
    // slacks meet extreme data too.
    let soft = SoftRows { state: vec![0], general: vec![0], ..SoftRows::default() };
    let dims = QpDims { ng: 1, soft, ..QpDims::new(4, vec![1]) };
    let mut engine =
        RiccatiQp::<2, 1>::new(dims.clone(), RiccatiSettings { max_iter: 50, ..RiccatiSettings::default() });
    let mut solution = OcpQpSolution::new(&dims);
    for _ in 0..cases(1000) {
        let mut qp = OcpQp::<2, 1>::new(dims.clone());
        for k in 0..dims.n {
            qp.A[k] = kestrel::nalgebra::SMatrix::identity();
            qp.B[k][(1, 0)] = 0.1;
            qp.Q[k] = kestrel::nalgebra::SMatrix::identity();
            qp.R[k] = kestrel::nalgebra::SMatrix::identity();
        }
        qp.Q[dims.n] = kestrel::nalgebra::SMatrix::identity();
        for _ in 0..rng.random_range(1..5) {
            let k = rng.random_range(0..dims.n);
            match rng.random_range(0..9) {
                0 => qp.A[k][(rng.random_range(0..2), rng.random_range(0..2))] = extreme(&mut rng),
                1 => qp.Q[k][(0, 0)] = extreme(&mut rng),
                2 => qp.R[k][(0, 0)] = extreme(&mut rng),
                3 => qp.q[k][0] = extreme(&mut rng),
                4 => (qp.lbu[k][0], qp.ubu[k][0]) = (extreme(&mut rng), extreme(&mut rng)),
                5 => qp.x0[rng.random_range(0..2)] = extreme(&mut rng),
                6 => (qp.lbx[k + 1][0], qp.ubx[k + 1][0]) = (extreme(&mut rng), extreme(&mut rng)),
                7 => (qp.Zl[k][0], qp.zu[k][0]) = (extreme(&mut rng), extreme(&mut rng)),
                _ => {
                    (qp.lg[k][0], qp.ug[k][0], qp.C[k][(0, 0)]) =
                        (extreme(&mut rng), extreme(&mut rng), extreme(&mut rng))
                }
            }
        }
        if engine.solve(&qp, &mut solution).is_ok() {
            assert!(solution.x.iter().all(|x| x.iter().all(|v| v.is_finite())));
            assert!(solution.u.iter().all(|u| u.iter().all(|v| v.is_finite())));
        }
    }
}
