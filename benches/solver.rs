//! Solver benchmarks (criterion, `harness = false`), each with both QP
//! engines (`riccati` with [`RiccatiSettings::realtime`], `clarabel`):
//!
//! * `sqp_cold_start/<engine>/<reference>`: SQP to convergence (default
//!   settings, tolerance 1e-6) on each acados reference vector, from the
//!   hover guess every time;
//! * `rti/<engine>/prepare`, `rti/<engine>/feedback`: the two halves of one
//!   RTI iteration, timed separately in a closed-loop-like sequence (solve
//!   once, then repeatedly `shift_with_prediction(0.01)`, `prepare()`,
//!   `feedback(x̂)` with x̂ the predicted state slightly perturbed);
//! * `sqp_hessian/...` (percentile report only): Gauss-Newton, exact and
//!   adaptive Hessian on the saturated vector, where Gauss-Newton needs 89
//!   iterations to 1e-10;
//! * `clarabel_engine/...`: the Clarabel engine updating its data in place
//!   against `ClarabelSettings { rebuild_every_solve: true, .. }`, on a
//!   cold-start SQP and on RTI feedbacks.
//!
//! Criterion reports means and medians; `percentile_report` then times the
//! same operations in its own loop and prints median, p99 and the ratio
//! Riccati / Clarabel of the medians (only under `cargo bench`, not in
//! criterion's test mode). The comparison with acados is
//! `bench/acados/run`.
//!
//! `cargo bench --bench solver` (about two minutes).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode};
use kestrel::nalgebra::SVector;
use kestrel::qp::clarabel::{ClarabelQp, ClarabelSettings};
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{HessianApproximation, SqpSettings, SqpStatus};
use kestrel_app::benchmark::{QuadrotorOcpConfig, default_parameters};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::spec::BenchmarkSpec;

type X = SVector<f64, { quadrotor::NX }>;
type U = SVector<f64, { quadrotor::NU }>;

const REFERENCES: [&str; 4] =
    ["line_t0.50_nominal", "circle_t4.00_offset", "lemniscate_t3.00_offset", "circle_t0.50_saturated"];
/// The instance of the engine comparison and of the RTI loop.
const ENGINE_CASE: &str = "circle_t4.00_offset";
/// RTI shift per control step (s).
const CONTROL_DT: f64 = 0.01;
/// Steps after which the closed loop restarts from the converged solution.
const LOOP_LENGTH: usize = 100;

fn reference(name: &str) -> Instance {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("data/benchmark/reference/{name}.json"));
    Instance::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn config(instance: &Instance) -> QuadrotorOcpConfig {
    let defaults =
        QuadrotorOcpConfig { params: default_parameters(), ..QuadrotorOcpConfig::from_spec(&BenchmarkSpec::builtin()) };
    defaults.with_instance(instance).expect("reference vector has the benchmark's dimensions")
}

/// A QP engine and its settings.
#[derive(Clone)]
enum Engine {
    Riccati,
    Clarabel(Box<ClarabelSettings>),
}

impl Engine {
    fn label(&self) -> &'static str {
        match self {
            Engine::Riccati => "riccati",
            Engine::Clarabel(_) => "clarabel",
        }
    }

    /// The SQP solver for `ocp` on this engine, default settings.
    fn solver(&self, ocp: quadrotor::Ocp) -> quadrotor::Solver {
        self.solver_with(ocp, SqpSettings::default())
    }

    fn solver_with(&self, ocp: quadrotor::Ocp, settings: SqpSettings) -> quadrotor::Solver {
        match self {
            Engine::Riccati => quadrotor::Solver::with_riccati_settings(ocp, settings, RiccatiSettings::realtime()),
            Engine::Clarabel(clarabel) => {
                quadrotor::Solver::new(ocp, settings, Box::new(ClarabelQp::new((**clarabel).clone())))
            }
        }
        .unwrap()
    }
}

/// The engines compared, the peer last.
fn engines() -> [Engine; 2] {
    [Engine::Riccati, Engine::Clarabel(Box::default())]
}

fn solver(instance: &Instance, engine: Engine) -> quadrotor::Solver {
    let mut ocp = config(instance).build().unwrap();
    instance.apply(&mut ocp).unwrap();
    engine.solver(ocp)
}

fn rebuilding() -> ClarabelSettings {
    ClarabelSettings { rebuild_every_solve: true, ..ClarabelSettings::default() }
}

/// A solver for one instance that times cold-start SQP solves.
struct ColdStart {
    solver: quadrotor::Solver,
    guess: (X, U),
}

impl ColdStart {
    fn new(instance: &Instance, engine: Engine) -> Self {
        let mut x = X::zeros();
        x.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
        x[state::QW] = 1.0;
        let u = U::from(config(instance).hover_input());
        Self { solver: solver(instance, engine), guess: (x, u) }
    }

    /// The same with other SQP settings (Riccati engine).
    fn with_settings(instance: &Instance, settings: SqpSettings) -> Self {
        let mut cold = Self::new(instance, Engine::Riccati);
        let mut ocp = config(instance).build().unwrap();
        instance.apply(&mut ocp).unwrap();
        cold.solver = Engine::Riccati.solver_with(ocp, settings);
        cold
    }

    fn run(&mut self) -> Duration {
        self.solver.set_constant_guess(&self.guess.0, &self.guess.1).unwrap();
        let start = Instant::now();
        let report = self.solver.solve().unwrap();
        let elapsed = start.elapsed();
        assert_eq!(report.status, SqpStatus::Converged);
        black_box(report);
        elapsed
    }
}

/// The closed-loop-like RTI sequence.
struct ClosedLoop {
    solver: quadrotor::Solver,
    x0: Vec<f64>,
    solution: (Vec<X>, Vec<U>),
    steps: usize,
    seed: u64,
}

impl ClosedLoop {
    fn new(instance: &Instance, engine: Engine) -> Self {
        let mut cold = ColdStart::new(instance, engine);
        cold.run();
        let solution = (cold.solver.states().to_vec(), cold.solver.inputs().to_vec());
        Self { solver: cold.solver, x0: instance.x0.clone(), solution, steps: 0, seed: 0x2545_f491_4f6c_dd1d }
    }

    /// Uniform in [-1, 1] (a fixed LCG: every run sees the same sequence).
    fn noise(&mut self) -> f64 {
        self.seed = self.seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (self.seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    /// One control step; returns the times of prepare and feedback.
    fn step(&mut self) -> (Duration, Duration) {
        if self.steps % LOOP_LENGTH == 0 {
            self.solver.set_initial_guess(&self.solution.0, &self.solution.1).unwrap();
            self.solver.ocp_mut().set_x0(&self.x0).unwrap();
        }
        self.steps += 1;
        self.solver.shift_with_prediction(CONTROL_DT).unwrap();
        let start = Instant::now();
        black_box(self.solver.prepare().unwrap());
        let prepare = start.elapsed();
        // The "measured" state: the prediction at t + dt, slightly off.
        let mut x0 = self.solver.states()[0];
        for (i, v) in x0.iter_mut().enumerate() {
            if i < 6 {
                *v += 1e-4 * self.noise();
            } else if i >= state::WX {
                *v += 1e-3 * self.noise();
            }
        }
        let start = Instant::now();
        let report = self.solver.feedback(x0.as_slice()).unwrap();
        let feedback = start.elapsed();
        black_box(report);
        (prepare, feedback)
    }
}

fn bench_sqp(c: &mut Criterion) {
    let mut group = c.benchmark_group("sqp_cold_start");
    group.sampling_mode(SamplingMode::Flat).sample_size(10);
    for engine in engines() {
        for name in REFERENCES {
            let mut cold = ColdStart::new(&reference(name), engine.clone());
            group.bench_function(format!("{}/{name}", engine.label()), |b| {
                b.iter_custom(|iters| (0..iters).map(|_| cold.run()).sum())
            });
        }
    }
    group.finish();
}

fn bench_rti(c: &mut Criterion) {
    let instance = reference(ENGINE_CASE);
    let mut group = c.benchmark_group("rti");
    for engine in engines() {
        let label = engine.label();
        group.sampling_mode(SamplingMode::Auto).sample_size(30);
        let mut lp = ClosedLoop::new(&instance, engine.clone());
        group.bench_function(format!("{label}/prepare"), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| lp.step().0).sum())
        });
        // Each timed feedback costs a whole control step: flat sampling.
        group.sampling_mode(SamplingMode::Flat).sample_size(20);
        let mut lp = ClosedLoop::new(&instance, engine);
        group.bench_function(format!("{label}/feedback"), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| lp.step().1).sum())
        });
    }
    group.finish();
}

fn bench_engine(c: &mut Criterion) {
    let instance = reference(ENGINE_CASE);
    let mut group = c.benchmark_group("clarabel_engine");
    group.sampling_mode(SamplingMode::Flat).sample_size(10);
    for (label, engine) in [("in_place", ClarabelSettings::default()), ("rebuild", rebuilding())] {
        let mut cold = ColdStart::new(&instance, Engine::Clarabel(Box::new(engine.clone())));
        group.bench_function(format!("sqp_cold_start/{label}"), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| cold.run()).sum())
        });
        let mut lp = ClosedLoop::new(&instance, Engine::Clarabel(Box::new(engine)));
        group.bench_function(format!("rti_feedback/{label}"), |b| {
            b.iter_custom(|iters| (0..iters).map(|_| lp.step().1).sum())
        });
    }
    group.finish();
}

/// Percentile `p` of sorted samples, by the reports' one definition.
fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let seconds: Vec<f64> = sorted.iter().map(Duration::as_secs_f64).collect();
    Duration::from_secs_f64(kestrel_app::report::percentile(&seconds, p))
}

/// Runs `sample` for about `budget` (at least `min` and at most `max`
/// times), prints its median and p99 (and the ratio of the median to
/// `peer_median`, if given) and returns the median.
fn report_line(
    name: &str,
    budget: Duration,
    (min, max): (usize, usize),
    peer_median: Option<Duration>,
    mut sample: impl FnMut() -> Duration,
) -> Duration {
    let start = Instant::now();
    let mut samples = Vec::with_capacity(max);
    while samples.len() < max && (samples.len() < min || start.elapsed() < budget) {
        samples.push(sample());
    }
    samples.sort_unstable();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let median = percentile(&samples, 50.0);
    let ratio = peer_median.map_or(String::new(), |peer| format!("{:>8.3}", median.as_secs_f64() / peer.as_secs_f64()));
    println!(
        "{name:<46} {:>6} {:>10.1} {:>10.1} {:>10.1} {ratio}",
        samples.len(),
        us(median),
        us(percentile(&samples, 99.0)),
        us(*samples.last().unwrap())
    );
    median
}

/// Median and p99 per benchmark from a plain timing loop (criterion prints
/// no p99); each Riccati line also gives its ratio to the Clarabel line
/// measured just before it.
fn percentile_report() {
    let budget = Duration::from_secs(1);
    let (few, many) = ((10, 2000), (200, 20_000));
    println!();
    println!("percentiles from a separate timing loop (one sample = one call, µs; ratio = riccati / clarabel median):");
    println!("{:<46} {:>6} {:>10} {:>10} {:>10} {:>8}", "benchmark", "n", "median", "p99", "max", "ratio");
    let [riccati, clarabel] = engines();
    for name in REFERENCES {
        let mut cold = ColdStart::new(&reference(name), clarabel.clone());
        let peer = report_line(&format!("sqp_cold_start/clarabel/{name}"), budget, few, None, || cold.run());
        let mut cold = ColdStart::new(&reference(name), riccati.clone());
        report_line(&format!("sqp_cold_start/riccati/{name}"), budget, few, Some(peer), || cold.run());
    }
    let instance = reference(ENGINE_CASE);
    for phase in [0, 1] {
        let name = ["prepare", "feedback"][phase];
        let mut lp = ClosedLoop::new(&instance, clarabel.clone());
        let peer = report_line(&format!("rti/clarabel/{name}"), budget, many, None, || {
            let (prepare, feedback) = lp.step();
            [prepare, feedback][phase]
        });
        let mut lp = ClosedLoop::new(&instance, riccati.clone());
        report_line(&format!("rti/riccati/{name}"), budget, many, Some(peer), || {
            let (prepare, feedback) = lp.step();
            [prepare, feedback][phase]
        });
    }
    // The Hessian options on the vector where Gauss-Newton is slow (ratio
    // to Gauss-Newton), to the tolerance of the acados vectors.
    println!(
        "{:<46} {:>6} {:>10} {:>10} {:>10} {:>8}",
        "sqp_hessian (Riccati, tol 1e-10)", "n", "median", "p99", "max", "/ gn"
    );
    let saturated = reference("circle_t0.50_saturated");
    let tight = SqpSettings { max_iter: 200, ..SqpSettings::default() }.with_tolerance(1e-10);
    let mut peer = None;
    for hessian in [HessianApproximation::GaussNewton, HessianApproximation::Exact, HessianApproximation::Adaptive] {
        let mut cold = ColdStart::with_settings(&saturated, SqpSettings { hessian, ..tight.clone() });
        let median =
            report_line(&format!("sqp_hessian/{hessian:?}/circle_t0.50_saturated"), budget, few, peer, || cold.run());
        peer = peer.or(Some(median));
    }
    for (label, engine) in [("in_place", ClarabelSettings::default()), ("rebuild", rebuilding())] {
        let mut cold = ColdStart::new(&instance, Engine::Clarabel(Box::new(engine.clone())));
        report_line(&format!("clarabel_engine/sqp_cold_start/{label}"), budget, few, None, || cold.run());
        let mut lp = ClosedLoop::new(&instance, Engine::Clarabel(Box::new(engine)));
        report_line(&format!("clarabel_engine/rti_feedback/{label}"), budget, many, None, || lp.step().1);
    }
}

fn main() {
    let mut criterion = Criterion::default()
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1500))
        .configure_from_args();
    bench_sqp(&mut criterion);
    bench_rti(&mut criterion);
    bench_engine(&mut criterion);
    criterion.final_summary();
    // Only when benchmarking: `cargo test --benches` runs criterion in test mode.
    if std::env::args().any(|a| a == "--bench") {
        percentile_report();
    }
}
