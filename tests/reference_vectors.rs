//! kestrel's SQP against the acados reference solutions of the benchmark OCP
//! (`data/benchmark/reference/`, converged by acados to 1e-10).

use std::path::PathBuf;

use kestrel::nalgebra::SVector;
use kestrel::sqp::{SqpSettings, SqpStatus};
use kestrel_app::benchmark::{QuadrotorOcpConfig, default_parameters};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor;
use kestrel_app::spec::BenchmarkSpec;

fn reference_files() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/reference");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json") && !p.ends_with("trajectory_samples.json"))
        .collect();
    files.sort();
    assert!(files.len() >= 4, "expected the acados reference vectors in {}", dir.display());
    files
}

#[derive(Clone, Copy, Debug)]
enum Engine {
    Clarabel,
    Riccati,
}

fn solver_for(instance: &Instance, settings: SqpSettings, engine: Engine) -> quadrotor::Solver {
    let config =
        QuadrotorOcpConfig { params: default_parameters(), ..QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin()) }
            .with_instance(instance)
            .expect("reference vector has the benchmark's dimensions");
    let mut ocp = config.build().unwrap();
    instance.apply(&mut ocp).unwrap();
    let mut solver = match engine {
        Engine::Clarabel => quadrotor::Solver::with_clarabel(ocp, settings),
        Engine::Riccati => quadrotor::Solver::with_riccati(ocp, settings),
    }
    .unwrap();
    // Cold start: hover at the initial position, level attitude.
    let mut hover = SVector::<f64, 13>::zeros();
    hover.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
    hover[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&hover, &SVector::from(config.hover_input())).unwrap();
    solver
}

#[test]
fn sqp_matches_acados_reference_vectors_clarabel() {
    matches_acados(Engine::Clarabel);
}

#[test]
fn sqp_matches_acados_reference_vectors_riccati() {
    matches_acados(Engine::Riccati);
}

fn matches_acados(engine: Engine) {
    let arm_fmax = 0.0397 * 2.25 * 0.027 * 9.81 / 4.0;
    let input_scale = [1.0, arm_fmax, arm_fmax, arm_fmax];
    let mut worst = (0.0f64, 0.0f64, 0.0f64);
    for path in reference_files() {
        let instance = Instance::load(&path).unwrap();
        let mut solver = solver_for(
            &instance,
            SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-10),
            engine,
        );
        let report = solver.solve().unwrap();
        assert_eq!(report.status, SqpStatus::Converged, "{}: {report:?}", path.display());
        let (xs, us) = (instance.x.as_ref().unwrap(), instance.u.as_ref().unwrap());
        let dx = xs
            .iter()
            .zip(solver.states())
            .flat_map(|(r, x)| r.iter().zip(x.iter()).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        let du = us
            .iter()
            .zip(solver.inputs())
            .flat_map(|(r, u)| r.iter().zip(u.iter()).zip(input_scale).map(|((a, b), s)| (a - b).abs() / s))
            .fold(0.0, f64::max);
        let cost_ref = instance.cost.unwrap();
        let dcost = (solver.cost() - cost_ref).abs() / cost_ref.abs();
        println!(
            "{engine:?} {}: {} SQP iterations, {} QP iterations, kkt {:.1e}; |dX| {dx:.2e}, |dU|/scale {du:.2e}, cost rel {dcost:.2e}",
            path.file_name().unwrap().to_string_lossy(),
            report.sqp_iterations,
            report.qp_iterations,
            report.residuals.max()
        );
        assert!(dx <= 1e-6, "{}: state deviation {dx:e}", path.display());
        assert!(du <= 1e-6, "{}: scaled input deviation {du:e}", path.display());
        assert!(dcost <= 1e-8, "{}: cost deviation {dcost:e}", path.display());
        worst = (worst.0.max(dx), worst.1.max(du), worst.2.max(dcost));
    }
    println!("{engine:?} worst: |dX| {:.2e}, |dU|/scale {:.2e}, cost rel {:.2e}", worst.0, worst.1, worst.2);
}

#[test]
fn cold_start_from_hover_converges_with_default_settings() {
    for (path, engine) in
        reference_files().into_iter().flat_map(|p| [(p.clone(), Engine::Clarabel), (p, Engine::Riccati)])
    {
        let instance = Instance::load(&path).unwrap();
        let mut solver = solver_for(&instance, SqpSettings::default(), engine);
        let report = solver.solve().unwrap();
        assert_eq!(report.status, SqpStatus::Converged, "{}: {report:?}", path.display());
        assert!(report.residuals.max() <= 1e-6);
        println!("{engine:?} {}: converged in {} iterations", path.display(), report.sqp_iterations);
    }
}

/// The line search backtracks from a far guess (no thrust anywhere on the
/// saturated vector), converges, and lands on the full-step solution; from
/// the hover guess it takes full steps, so it costs no iterations.
#[test]
fn line_search_backtracks_far_away_and_reaches_the_same_solution() {
    let path = reference_files().into_iter().find(|p| p.ends_with("circle_t0.50_saturated.json")).unwrap();
    let instance = Instance::load(&path).unwrap();
    // Gauss-Newton throughout (the adaptive default switches on this vector).
    let tight = |line_search| {
        let hessian = kestrel::sqp::HessianApproximation::GaussNewton;
        SqpSettings { line_search, hessian, max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-10)
    };
    let mut full = solver_for(&instance, tight(false), Engine::Riccati);
    let full_report = full.solve().unwrap();
    let mut searched = solver_for(&instance, tight(true), Engine::Riccati);
    let near = searched.solve().unwrap();
    assert_eq!(near.shortest_step, 1.0, "from the hover guess every step is full");
    assert_eq!(near.sqp_iterations, full_report.sqp_iterations);
    let mut hover = SVector::<f64, 13>::zeros();
    hover[quadrotor::state::QW] = 1.0;
    searched.set_constant_guess(&hover, &SVector::zeros()).unwrap();
    let far = searched.solve().unwrap();
    println!(
        "line search from zero thrust: {:?} in {} iterations, shortest step {}",
        far.status, far.sqp_iterations, far.shortest_step
    );
    assert_eq!(far.status, SqpStatus::Converged);
    assert!(far.shortest_step < 1.0, "the search must have backtracked");
    let dx = full.states().iter().zip(searched.states()).map(|(a, b)| (a - b).amax()).fold(0.0, f64::max);
    let du = full.inputs().iter().zip(searched.inputs()).map(|(a, b)| (a - b).amax()).fold(0.0, f64::max);
    assert!(dx <= 1e-8 && du <= 1e-8, "different solutions: {dx:e}, {du:e}");
}

/// The exact Hessian (dynamics curvature weighted by the multipliers) on
/// every vector: the same optimum, and on the saturated one, where
/// Gauss-Newton converges only linearly (89 iterations to 1e-10, as acados),
/// in at most 20 iterations.
#[test]
fn exact_hessian_reaches_the_acados_optimum_in_few_iterations() {
    use kestrel::sqp::HessianApproximation;
    for path in reference_files() {
        let instance = Instance::load(&path).unwrap();
        let tight = SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-10);
        let gn_settings = SqpSettings { hessian: HessianApproximation::GaussNewton, ..tight.clone() };
        let mut gauss_newton = solver_for(&instance, gn_settings, Engine::Riccati);
        let gn = gauss_newton.solve().unwrap();
        let exact_settings = SqpSettings { hessian: HessianApproximation::Exact, ..tight };
        let mut exact = solver_for(&instance, exact_settings, Engine::Riccati);
        let report = exact.solve().unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(report.status, SqpStatus::Converged, "{name}: {report:?}");
        let (xs, us) = (instance.x.as_ref().unwrap(), instance.u.as_ref().unwrap());
        let deviation = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let dx = xs.iter().zip(exact.states()).map(|(r, x)| deviation(r, x.as_slice())).fold(0.0, f64::max);
        let du = us.iter().zip(exact.inputs()).map(|(r, u)| deviation(r, u.as_slice())).fold(0.0, f64::max);
        let dcost = (exact.cost() - instance.cost.unwrap()).abs() / instance.cost.unwrap().abs();
        println!(
            "{name}: exact Hessian {} SQP iterations (Gauss-Newton {}); |dX| {dx:.1e}, |dU| {du:.1e}, cost rel {dcost:.1e}",
            report.sqp_iterations, gn.sqp_iterations
        );
        assert!(dx <= 1e-6 && du <= 1e-6 && dcost <= 1e-8, "{name}: |dX| {dx:e}, |dU| {du:e}, cost {dcost:e}");
        // Against Gauss-Newton's own optimum (both to 1e-10): the same point.
        let dx_gn = gauss_newton.states().iter().zip(exact.states()).map(|(a, b)| (a - b).amax()).fold(0.0, f64::max);
        assert!(dx_gn <= 1e-8, "{name}: exact vs Gauss-Newton optimum {dx_gn:e}");
        assert!(report.sqp_iterations <= gn.sqp_iterations, "{name}: {report:?} vs {gn:?}");
        if name.contains("saturated") {
            assert!(gn.sqp_iterations > 50, "the saturated vector is the slow case for Gauss-Newton: {gn:?}");
            assert!(report.sqp_iterations <= 20, "{name}: {report:?}");
        }
    }
}
