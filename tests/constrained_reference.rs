//! kestrel's SQP against the acados reference solutions of the constrained
//! variant (`data/benchmark/constrained-reference/`, written by
//! `bench/acados/run vectors`, converged by acados to 1e-10): the same
//! states, inputs and objective, and the same active rows.
//!
//! The files carry the instance in the format of `data/benchmark/reference/`
//! and, under `check`, the active rows as the generating script classified
//! them; this test classifies kestrel's solution with the same rule and the
//! tolerance the file states, so a row that kestrel leaves inactive where
//! acados holds it at its bound (or the reverse) fails here even when the
//! trajectories happen to agree within tolerance.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use kestrel::nalgebra::{SVector, Vector4};
use kestrel::sqp::{HessianApproximation, SqpSettings, SqpStatus};
use kestrel_app::benchmark::{ConstrainedOcpConfig, QuadrotorOcpConfig};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::spec::BenchmarkSpec;

/// States and the objective: |kestrel - acados| / max(1, |acados|).
const STATE_TOL: f64 = 1e-6;
/// Inputs: |kestrel - acados| over the input's rotor-box half range (the
/// torques are thousandths of a N m; an absolute 1e-6 would hide errors of
/// a few parts in ten thousand of their range).
const INPUT_TOL: f64 = 1e-6;
const COST_TOL: f64 = 1e-6;

fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/constrained-reference")
}

fn reference_files() -> Vec<PathBuf> {
    let dir = reference_dir();
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    assert!(files.len() >= 4, "expected the acados reference vectors of the constrained variant in {}", dir.display());
    files
}

/// One active row: stage, row name (`rotor1`..`rotor4`, `tilt`, `floor`), side.
type Row = (usize, String, String);

/// What a reference file says beyond the instance.
struct Reference {
    instance: Instance,
    active: BTreeSet<Row>,
    active_tol: f64,
    hessian: String,
}

fn load(path: &Path) -> Reference {
    let instance = Instance::load(path).unwrap();
    let raw: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let check = &raw["check"];
    let active = check["active_rows"]
        .as_array()
        .expect("check.active_rows")
        .iter()
        .map(|r| {
            (
                usize::try_from(r[0].as_u64().unwrap()).unwrap(),
                r[1].as_str().unwrap().to_owned(),
                r[2].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    Reference {
        instance,
        active,
        active_tol: check["active_tol"].as_f64().expect("check.active_tol"),
        hessian: raw["solver"]["hessian"].as_str().expect("solver.hessian").to_owned(),
    }
}

fn config(instance: &Instance) -> ConstrainedOcpConfig {
    let spec = BenchmarkSpec::builtin();
    let base = QuadrotorOcpConfig::from_spec(&spec).with_instance(instance).expect("benchmark dimensions");
    ConstrainedOcpConfig { base, ..ConstrainedOcpConfig::from_spec(&spec).unwrap() }
}

#[derive(Clone, Copy, Debug)]
enum Engine {
    Riccati,
    Clarabel,
}

/// Where the SQP starts.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Start {
    /// The cold start the files were made from: every node hover at x0's
    /// position, level, hover thrust.
    Hover,
    /// The same cold start with the exact Hessian (the tilt row's and the
    /// dynamics' curvature weighted by their multipliers).
    HoverExactHessian,
    /// acados' solution (multipliers zero), to a tolerance of 1e-7: see
    /// [`riccati_lemniscate_t3_00_rolled`].
    Reference,
}

/// kestrel's SQP (Gauss-Newton, full steps) to 1e-10 (from `Start::Hover`).
fn solve(
    config: &ConstrainedOcpConfig,
    instance: &Instance,
    engine: Engine,
    start: Start,
) -> (quadrotor::Solver, SqpStatus) {
    let mut ocp = config.build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let tol = if start == Start::Reference { 1e-7 } else { 1e-10 };
    let hessian =
        if start == Start::HoverExactHessian { HessianApproximation::Exact } else { HessianApproximation::GaussNewton };
    let settings = SqpSettings { max_iter: 500, hessian, ..SqpSettings::default() }.with_tolerance(tol);
    let mut solver = match engine {
        Engine::Riccati => quadrotor::Solver::with_riccati(ocp, settings),
        Engine::Clarabel => quadrotor::Solver::with_clarabel(ocp, settings),
    }
    .unwrap();
    let mut hover = SVector::<f64, { quadrotor::NX }>::zeros();
    hover.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
    hover[state::QW] = 1.0;
    solver.set_constant_guess(&hover, &SVector::from(config.base.hover_input())).unwrap();
    if start == Start::Reference {
        let xs: Vec<_> = instance.x.as_ref().unwrap().iter().map(|x| SVector::from_column_slice(x)).collect();
        let us: Vec<_> = instance.u.as_ref().unwrap().iter().map(|u| SVector::from_column_slice(u)).collect();
        solver.set_initial_guess(&xs, &us).unwrap();
    }
    let report = solver.solve().unwrap();
    if start == Start::Reference {
        assert_eq!(report.sqp_iterations, 1, "acados' solution is not a solution of kestrel's problem: {report:?}");
    }
    println!(
        "  {engine:?} from {start:?}: {:?} after {} SQP iterations ({} QP iterations), KKT residual {:.1e}",
        report.status,
        report.sqp_iterations,
        report.qp_iterations,
        report.residuals.max()
    );
    (solver, report.status)
}

/// The active rows of a solution by the rule of the generating script: a
/// rotor row within `tol` of 0 or F_max (stages 0..N-1), the tilt or the
/// floor row within `tol` of its bound or beyond it (stages 1..N).
fn active_rows(
    config: &ConstrainedOcpConfig,
    xs: &[SVector<f64, { quadrotor::NX }>],
    us: &[SVector<f64, { quadrotor::NU }>],
    tol: f64,
) -> BTreeSet<Row> {
    let mut rows = BTreeSet::new();
    let row = |k: usize, name: &str, side: &str| (k, name.to_owned(), side.to_owned());
    for (k, u) in us.iter().enumerate() {
        let thrusts = config.inverse_mixer * Vector4::from_column_slice(u.as_slice());
        for (i, f) in thrusts.iter().enumerate() {
            let name = format!("rotor{}", i + 1);
            if *f <= tol {
                rows.insert(row(k, &name, "lower"));
            }
            if config.f_max - f <= tol {
                rows.insert(row(k, &name, "upper"));
            }
        }
    }
    for (k, x) in xs.iter().enumerate().skip(1) {
        let tilt = 1.0 - 2.0 * (x[state::QX] * x[state::QX] + x[state::QY] * x[state::QY]);
        if tilt - config.tilt_cos <= tol {
            rows.insert(row(k, "tilt", "lower"));
        }
        if x[state::PZ] - config.z_min <= tol {
            rows.insert(row(k, "floor", "lower"));
        }
    }
    rows
}

/// Largest deviations of kestrel's solution from the file's: states and
/// cost relative to max(1, |acados|), inputs over the rotor-box half range.
fn deviations(solver: &quadrotor::Solver, instance: &Instance) -> (f64, f64, f64) {
    let (lbu, ubu) = BenchmarkSpec::builtin().vehicle.input_bounds();
    let scale: Vec<f64> = lbu.iter().zip(ubu).map(|(l, u)| 0.5 * (u - l)).collect();
    let (xs, us) = (instance.x.as_ref().unwrap(), instance.u.as_ref().unwrap());
    assert_eq!((xs.len(), us.len()), (solver.states().len(), solver.inputs().len()));
    let dx = xs
        .iter()
        .zip(solver.states())
        .flat_map(|(r, x)| r.iter().zip(x.iter()).map(|(a, b)| (a - b).abs() / a.abs().max(1.0)))
        .fold(0.0, f64::max);
    let du = us
        .iter()
        .zip(solver.inputs())
        .flat_map(|(r, u)| r.iter().zip(u.iter()).zip(&scale).map(|((a, b), s)| (a - b).abs() / s))
        .fold(0.0, f64::max);
    let cost = instance.cost.unwrap();
    (dx, du, (solver.cost() - cost).abs() / cost.abs().max(1.0))
}

fn matches_acados(name: &str, engine: Engine, start: Start) {
    let path = reference_dir().join(format!("{name}.json"));
    let reference = load(&path);
    let instance = &reference.instance;
    let config = config(instance);
    println!("{name} (acados Hessian: {}):", reference.hessian);
    let (solver, status) = solve(&config, instance, engine, start);
    assert_eq!(status, SqpStatus::Converged, "{name}: kestrel did not converge");
    let (dx, du, dcost) = deviations(&solver, instance);
    let active = active_rows(&config, solver.states(), solver.inputs(), reference.active_tol);
    println!(
        "  |dX| {dx:.2e}, |dU|/range {du:.2e}, cost rel {dcost:.2e} (kestrel {:.12e}, acados {:.12e}); {} active rows",
        solver.cost(),
        instance.cost.unwrap(),
        active.len()
    );
    assert!(dx <= STATE_TOL, "{name}: state deviation {dx:e}");
    assert!(du <= INPUT_TOL, "{name}: scaled input deviation {du:e}");
    assert!(dcost <= COST_TOL, "{name}: cost deviation {dcost:e}");
    let (missing, extra): (Vec<_>, Vec<_>) =
        (reference.active.difference(&active).collect(), active.difference(&reference.active).collect());
    assert!(
        missing.is_empty() && extra.is_empty(),
        "{name}: active only in acados {missing:?}, only in kestrel {extra:?}"
    );
}

/// Every file in the folder has a test below: a new vector cannot be added
/// without one, and every listed one exists.
#[test]
fn every_reference_vector_is_tested() {
    let files: BTreeSet<String> =
        reference_files().iter().map(|p| p.file_stem().unwrap().to_string_lossy().into_owned()).collect();
    let tested: BTreeSet<String> = CASES.iter().map(|s| (*s).to_owned()).collect();
    assert_eq!(files, tested);
}

/// The vectors cover what they are meant to: one with nothing active, and
/// each kind of row active in at least one (the terminal floor row too).
#[test]
fn the_vectors_cover_every_kind_of_row() {
    let n = BenchmarkSpec::builtin().ocp.horizon_steps;
    let mut kinds = BTreeSet::new();
    let mut none_active = false;
    for path in reference_files() {
        let reference = load(&path);
        none_active |= reference.active.is_empty();
        for (k, name, _) in &reference.active {
            kinds.insert(if name.starts_with("rotor") { "rotor".to_owned() } else { name.clone() });
            if *k == n {
                kinds.insert(format!("terminal {name}"));
            }
        }
    }
    assert!(none_active, "no vector without active rows");
    for kind in ["rotor", "tilt", "floor", "terminal floor"] {
        assert!(kinds.contains(kind), "no vector with an active {kind} row: {kinds:?}");
    }
}

const CASES: [&str; 6] = [
    "circle_t0.50_saturated",
    "circle_t4.00_lateral",
    "lemniscate_t3.00_rolled",
    "line_t0.00_falling",
    "line_t0.50_nominal",
    "line_t0.50_plunging",
];

#[test]
fn riccati_circle_t0_50_saturated() {
    matches_acados("circle_t0.50_saturated", Engine::Riccati, Start::Hover);
}

#[test]
fn riccati_circle_t4_00_lateral() {
    matches_acados("circle_t4.00_lateral", Engine::Riccati, Start::Hover);
}

/// The tilt row violated at stage 1 (slack 0.08): its multiplier is at
/// least z_l = 100, and that times the curvature of 1 - 2 (qx² + qy²) is a
/// Hessian term of 400 or more on qx, qy, against least-squares weights of
/// 0.5 × step on q. Gauss-Newton leaves that term out, and there the
/// solution is a repelling fixed point of full-step Gauss-Newton SQP: from
/// acados' solution kestrel's iterates move away by a factor 4 to 80 per
/// iteration (1e-10, 1e-9, 8e-8, ..., 16 after 10), and from the cold start
/// they cycle (KKT residual ~1e3 after 500 iterations). acados'
/// Gauss-Newton SQP does the same on this instance; its file was converged
/// with that Hessian term added (`solver.hessian = "tilt-curvature"`),
/// which changes the way to the solution, not the solution. So kestrel is
/// started at acados' solution: one SQP iteration must find it a KKT point
/// of kestrel's problem (stationarity 1.6e-8, the size of the first
/// Gauss-Newton step's error) and leave it where it is.
#[test]
fn riccati_lemniscate_t3_00_rolled() {
    matches_acados("lemniscate_t3.00_rolled", Engine::Riccati, Start::Reference);
}

#[test]
#[ignore = "full-step Gauss-Newton SQP does not converge on this instance from the cold start, kestrel's and acados' alike (see riccati_lemniscate_t3_00_rolled)"]
fn riccati_lemniscate_t3_00_rolled_cold_start() {
    matches_acados("lemniscate_t3.00_rolled", Engine::Riccati, Start::Hover);
}

/// With the exact Hessian the term Gauss-Newton leaves out is there, and
/// the cold start converges to acados' solution.
#[test]
fn riccati_lemniscate_t3_00_rolled_exact_hessian_cold_start() {
    matches_acados("lemniscate_t3.00_rolled", Engine::Riccati, Start::HoverExactHessian);
}

#[test]
fn riccati_line_t0_00_falling() {
    matches_acados("line_t0.00_falling", Engine::Riccati, Start::Hover);
}

#[test]
fn riccati_line_t0_50_nominal() {
    matches_acados("line_t0.50_nominal", Engine::Riccati, Start::Hover);
}

#[test]
fn riccati_line_t0_50_plunging() {
    matches_acados("line_t0.50_plunging", Engine::Riccati, Start::Hover);
}

#[test]
fn clarabel_circle_t0_50_saturated() {
    matches_acados("circle_t0.50_saturated", Engine::Clarabel, Start::Hover);
}

#[test]
fn clarabel_circle_t4_00_lateral() {
    matches_acados("circle_t4.00_lateral", Engine::Clarabel, Start::Hover);
}

/// As [`riccati_lemniscate_t3_00_rolled`], with Clarabel.
#[test]
fn clarabel_lemniscate_t3_00_rolled() {
    matches_acados("lemniscate_t3.00_rolled", Engine::Clarabel, Start::Reference);
}

#[test]
#[ignore = "full-step Gauss-Newton SQP does not converge on this instance from the cold start, kestrel's and acados' alike (see riccati_lemniscate_t3_00_rolled)"]
fn clarabel_lemniscate_t3_00_rolled_cold_start() {
    matches_acados("lemniscate_t3.00_rolled", Engine::Clarabel, Start::Hover);
}

#[test]
fn clarabel_line_t0_00_falling() {
    matches_acados("line_t0.00_falling", Engine::Clarabel, Start::Hover);
}

#[test]
fn clarabel_line_t0_50_nominal() {
    matches_acados("line_t0.50_nominal", Engine::Clarabel, Start::Hover);
}

#[test]
fn clarabel_line_t0_50_plunging() {
    matches_acados("line_t0.50_plunging", Engine::Clarabel, Start::Hover);
}
