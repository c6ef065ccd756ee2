//! The Riccati engine's AVX2/FMA build against its baseline build on the
//! quadrotor benchmark OCPs: on the nominal OCP the same SQP iterates and
//! RTI steps (hot start included) to round-off (FMA rounds the fused
//! multiply-adds once, so to 1e-12 relative, not bit for bit); on the
//! constrained OCP, whose cold start takes a long interior-point path, to
//! the SQP tolerance.

use std::path::PathBuf;

use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::{RiccatiKernel, RiccatiQp, RiccatiSettings};
use kestrel::sqp::{SqpSettings, SqpStatus};
use kestrel_app::benchmark::{ConstrainedOcpConfig, QuadrotorOcpConfig, default_parameters};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::spec::BenchmarkSpec;

const NX: usize = quadrotor::NX;
const NU: usize = quadrotor::NU;

/// Largest difference relative to the larger magnitude (at least 1), on
/// the nominal OCP.
const REL_TOL: f64 = 1e-12;
/// The constrained OCP's cold start from hover takes ~90 interior-point
/// iterations over 8 SQP iterations, and round-off changes that path (91
/// against 94 iterations): the two builds agree to the SQP tolerance
/// there, not to round-off.
const REL_TOL_LONG_PATH: f64 = 1e-6;

fn instance(dir: &str, name: &str) -> Instance {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark").join(dir).join(name);
    Instance::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn nominal_ocp(instance: &Instance) -> (quadrotor::Ocp, [f64; NU]) {
    let config =
        QuadrotorOcpConfig { params: default_parameters(), ..QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin()) }
            .with_instance(instance)
            .expect("benchmark dimensions");
    let mut ocp = config.build().unwrap();
    instance.apply(&mut ocp).unwrap();
    (ocp, config.hover_input())
}

fn constrained_ocp(instance: &Instance) -> (quadrotor::Ocp, [f64; NU]) {
    let spec = BenchmarkSpec::builtin();
    let base = QuadrotorOcpConfig::from_spec(&spec).with_instance(instance).expect("benchmark dimensions");
    let config = ConstrainedOcpConfig { base, ..ConstrainedOcpConfig::from_spec(&spec).unwrap() };
    let mut ocp = config.build().unwrap();
    instance.apply(&mut ocp).unwrap();
    (ocp, config.base.hover_input())
}

/// An SQP solver on `ocp` whose Riccati engine runs `kernel`, from hover.
fn solver(ocp: quadrotor::Ocp, hover_input: [f64; NU], x0: &[f64], kernel: RiccatiKernel) -> quadrotor::Solver {
    let mut engine = RiccatiQp::<NX, NU>::new(ocp.dims().qp_dims(), RiccatiSettings::realtime());
    engine.set_kernel(kernel).unwrap();
    assert_eq!(engine.kernel(), kernel);
    let settings = SqpSettings { max_iter: 50, ..SqpSettings::default() }.with_tolerance(1e-8);
    let mut solver = quadrotor::Solver::new(ocp, settings, Box::new(engine)).unwrap();
    let mut hover = SVector::<f64, NX>::zeros();
    hover.fixed_rows_mut::<3>(0).copy_from_slice(&x0[..3]);
    hover[state::QW] = 1.0;
    solver.set_constant_guess(&hover, &SVector::from(hover_input)).unwrap();
    solver
}

/// The largest relative difference of the two solvers' trajectories.
fn difference(a: &quadrotor::Solver, b: &quadrotor::Solver) -> f64 {
    let rel = |x: f64, y: f64| (x - y).abs() / x.abs().max(y.abs()).max(1.0);
    let xs = a.states().iter().zip(b.states()).flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(x, y)| rel(*x, *y)));
    let us = a.inputs().iter().zip(b.inputs()).flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(x, y)| rel(*x, *y)));
    xs.chain(us).fold(0.0, f64::max)
}

/// SQP to convergence, then RTI steps (prepare, shift, feedback at a moved
/// x0) with both builds, compared after each.
fn kernels_agree(
    build: fn(&Instance) -> (quadrotor::Ocp, [f64; NU]),
    dir: &str,
    name: &str,
    tol: f64,
    same_path: bool,
) {
    if !RiccatiKernel::Avx2Fma.is_available() {
        let mut engine = RiccatiQp::<NX, NU>::new(kestrel::qp::QpDims::default(), RiccatiSettings::default());
        assert!(engine.set_kernel(RiccatiKernel::Avx2Fma).is_err(), "a kernel this CPU lacks must be refused");
        eprintln!("  no AVX2/FMA on this CPU: only the refusal is tested");
        return;
    }
    let inst = instance(dir, name);
    let mut solvers = [RiccatiKernel::Baseline, RiccatiKernel::Avx2Fma].map(|kernel| {
        let (ocp, hover) = build(&inst);
        solver(ocp, hover, &inst.x0, kernel)
    });
    let reports = solvers.each_mut().map(|s| s.solve().unwrap());
    assert!(reports.iter().all(|r| r.status == SqpStatus::Converged), "{reports:?}");
    if same_path {
        assert_eq!(reports[0].sqp_iterations, reports[1].sqp_iterations, "{reports:?}");
        assert_eq!(reports[0].qp_iterations, reports[1].qp_iterations, "{reports:?}");
    }
    let d = difference(&solvers[0], &solvers[1]);
    eprintln!("  {name}: SQP, {} iterations, largest relative difference {d:.1e}", reports[0].sqp_iterations);
    assert!(d <= tol, "SQP iterates differ by {d:e}");
    let mut x0 = inst.x0.clone();
    let mut hot_steps = 0;
    for step in 0..10 {
        x0[0] += 1e-3;
        x0[4] += 2e-3;
        let h = solvers[0].ocp().step(0);
        let feedback = solvers.each_mut().map(|s| {
            s.shift(h).unwrap();
            s.prepare().unwrap();
            s.feedback(&x0).unwrap()
        });
        if same_path {
            assert_eq!(feedback[0].qp_iterations, feedback[1].qp_iterations, "step {step}: {feedback:?}");
        }
        hot_steps += usize::from(feedback[0].qp_iterations == 1);
        let d = difference(&solvers[0], &solvers[1]);
        eprintln!("  {name}: RTI step {step}, largest relative difference {d:.1e}");
        assert!(d <= tol, "RTI step {step}: iterates differ by {d:e}");
    }
    eprintln!("  {name}: 10 RTI steps agree ({hot_steps} feedback QPs in one iteration)");
}

#[test]
fn avx2_matches_baseline_on_the_nominal_ocp() {
    kernels_agree(nominal_ocp, "reference", "circle_t4.00_offset.json", REL_TOL, true);
    kernels_agree(nominal_ocp, "reference", "circle_t0.50_saturated.json", REL_TOL, true);
}

#[test]
fn avx2_matches_baseline_on_the_constrained_ocp() {
    kernels_agree(constrained_ocp, "constrained-reference", "circle_t4.00_lateral.json", REL_TOL_LONG_PATH, false);
    kernels_agree(constrained_ocp, "constrained-reference", "lemniscate_t3.00_rolled.json", REL_TOL_LONG_PATH, false);
}

#[test]
fn the_detected_kernel_runs_on_this_cpu() {
    assert!(RiccatiKernel::detect().is_available());
    assert!(RiccatiKernel::Baseline.is_available());
}
