//! The QP alone: the Riccati interior-point engine against Clarabel on the
//! benchmark QP, and the Riccati engine's scaling with the horizon N.
//!
//! The QP is the first SQP subproblem of the quadrotor benchmark OCP,
//! linearised around hover at the circle's start with the circle reference
//! over the horizon and an initial state off the guess, so that input bounds
//! are active in the first stages. Each sample is one cold solve (no warm
//! start), which is what a first SQP iteration pays.
//!
//! `cargo bench --bench qp` prints criterion's estimates, then a table of
//! median and p99 per solve and per stage from its own timing loop, and the
//! price of soft rows: the same QP with an active floor on the altitude
//! (hard, soft with L1 10 and L2 100) and with soft input bounds too.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use kestrel::nalgebra::SVector;
use kestrel::qp::clarabel::{ClarabelQp, ClarabelSettings};
use kestrel::qp::riccati::{RiccatiQp, RiccatiSettings};
use kestrel::qp::{OcpQp, OcpQpSolution, QpDims, QpSolver, SoftRows};
use kestrel::{Model, StepSensitivities};
use kestrel_app::benchmark::QuadrotorOcpConfig;
use kestrel_app::models::quadrotor::{self, Quadrotor, state};
use kestrel_app::spec::BenchmarkSpec;

const NX: usize = quadrotor::NX;
const NU: usize = quadrotor::NU;
const HORIZONS: [usize; 5] = [10, 20, 40, 80, 160];

/// The benchmark QP with horizon `n`.
fn benchmark_qp(n: usize) -> OcpQp<NX, NU> {
    benchmark_qp_with(QpDims::new(n, Vec::new()))
}

/// The benchmark QP with an altitude floor 0.31 m below the linearisation
/// point on stages 1..N (x0 is 0.3 m low and falling at 1 m/s: no input
/// keeps it, so the hard floor is infeasible) and the given soft rows.
fn floored_qp(n: usize, soft: SoftRows) -> OcpQp<NX, NU> {
    let mut qp = benchmark_qp_with(QpDims { soft, ..QpDims::new(n, vec![state::PZ]) });
    for k in 1..=n {
        qp.lbx[k][0] = -0.31;
    }
    for k in 0..=n {
        qp.zl[k].fill(10.0);
        qp.zu[k].fill(10.0);
        qp.Zl[k].fill(100.0);
        qp.Zu[k].fill(100.0);
    }
    qp
}

/// The benchmark QP for dimensions `dims` (bounds beyond the inputs unset).
fn benchmark_qp_with(dims: QpDims) -> OcpQp<NX, NU> {
    let n = dims.n;
    let spec = BenchmarkSpec::builtin();
    let mut config = QuadrotorOcpConfig::from_spec(&spec);
    config.horizon = n;
    let circle = spec.trajectory("circle").expect("built-in circle");
    let mut ocp = config.build().expect("benchmark OCP");
    let hover_u = SVector::<f64, NU>::from(config.hover_input());
    let mut x_lin = SVector::<f64, NX>::zeros();
    x_lin.fixed_rows_mut::<3>(0).copy_from(&circle.sample(0.0).r);
    x_lin[state::QW] = 1.0;
    let mut yref = [0.0; 17];
    for k in 0..n {
        let p = circle.sample(0.5 + k as f64 * config.step);
        yref[..3].copy_from_slice(p.r.as_slice());
        yref[3..6].copy_from_slice(p.v.as_slice());
        yref[6] = 1.0;
        yref[13..].copy_from_slice(hover_u.as_slice());
        ocp.set_yref(k, &yref).unwrap();
    }
    let end = circle.sample(0.5 + n as f64 * config.step).r;
    ocp.set_yref_e(&[end.x, end.y, end.z, 1.0, 0.0, 0.0, 0.0]).unwrap();

    let mut kernels = quadrotor::Kernels::new().unwrap();
    let params = Quadrotor::default_parameters();
    let mut qp = OcpQp::<NX, NU>::new(dims);
    let mut sens = StepSensitivities::default();
    let blocks = ocp.cost_blocks(0).clone();
    for k in 0..n {
        kernels.rk4_sensitivities_into(&x_lin, &hover_u, &params, config.step, &mut sens).unwrap();
        qp.A[k] = sens.a;
        qp.B[k] = sens.b;
        qp.b[k] = sens.x_next - x_lin;
        qp.Q[k] = blocks.Q;
        qp.S[k] = blocks.S;
        qp.R[k] = blocks.R;
        (qp.q[k], qp.r[k]) = ocp.stage_gradient(k, &x_lin, &hover_u);
        let (lbu, ubu) = ocp.input_bounds(k);
        qp.lbu[k] = lbu - hover_u;
        qp.ubu[k] = ubu - hover_u;
    }
    qp.Q[n] = *ocp.terminal_cost_block();
    qp.q[n] = ocp.terminal_gradient(&x_lin);
    // Falling at 1 m/s, 0.3 m low: the first inputs saturate.
    qp.x0[state::VZ] = -1.0;
    qp.x0[state::PZ] = -0.3;
    qp
}

fn cold_riccati(n: usize) -> RiccatiQp<NX, NU> {
    cold_riccati_for(QpDims::new(n, Vec::new()))
}

fn cold_riccati_for(dims: QpDims) -> RiccatiQp<NX, NU> {
    RiccatiQp::new(dims, RiccatiSettings { warm_start: false, ..Default::default() })
}

fn time_solves(engine: &mut dyn QpSolver<NX, NU>, qp: &OcpQp<NX, NU>, samples: usize) -> (Vec<Duration>, usize) {
    let mut sol = OcpQpSolution::new(&qp.dims);
    let mut times = Vec::with_capacity(samples);
    let mut iterations = 0;
    for _ in 0..samples {
        let t = Instant::now();
        let stats = engine.solve(black_box(qp), &mut sol).expect("benchmark QP solves");
        times.push(t.elapsed());
        iterations = stats.iterations;
    }
    times.sort();
    (times, iterations)
}

/// Quantile `q` in microseconds, by the reports' one percentile definition.
fn quantile_us(sorted: &[Duration], q: f64) -> f64 {
    let us: Vec<f64> = sorted.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    kestrel_app::report::percentile(&us, q * 100.0)
}

fn criterion_benches(c: &mut Criterion) {
    let qp = benchmark_qp(20);
    let mut group = c.benchmark_group("qp_n20");
    group.measurement_time(Duration::from_secs(3));
    let mut sol = OcpQpSolution::new(&qp.dims);
    let mut riccati = cold_riccati(20);
    group.bench_function("riccati", |b| b.iter(|| riccati.solve(black_box(&qp), &mut sol).unwrap()));
    let mut clarabel = ClarabelQp::<NX, NU>::new(ClarabelSettings::default());
    group.bench_function("clarabel", |b| b.iter(|| clarabel.solve(black_box(&qp), &mut sol).unwrap()));
    group.finish();
    let mut group = c.benchmark_group("riccati_horizon");
    group.measurement_time(Duration::from_secs(2));
    for n in HORIZONS {
        let qp = benchmark_qp(n);
        let mut engine = cold_riccati(n);
        let mut sol = OcpQpSolution::new(&qp.dims);
        group.bench_function(format!("N={n}"), |b| b.iter(|| engine.solve(black_box(&qp), &mut sol).unwrap()));
    }
    group.finish();
}

fn percentile_report() {
    println!("\n| engine | N | IPM iterations | median us | p99 us | median us per stage |");
    println!("|---|---:|---:|---:|---:|---:|");
    let qp = benchmark_qp(20);
    let (times, it) = time_solves(&mut ClarabelQp::<NX, NU>::new(ClarabelSettings::default()), &qp, 200);
    println!(
        "| clarabel | 20 | {it} | {:.1} | {:.1} | {:.2} |",
        quantile_us(&times, 0.5),
        quantile_us(&times, 0.99),
        quantile_us(&times, 0.5) / 20.0
    );
    for n in HORIZONS {
        let qp = benchmark_qp(n);
        let (times, it) = time_solves(&mut cold_riccati(n), &qp, 2000 / n.max(10) * 10);
        println!(
            "| riccati | {n} | {it} | {:.1} | {:.1} | {:.2} |",
            quantile_us(&times, 0.5),
            quantile_us(&times, 0.99),
            quantile_us(&times, 0.5) / n as f64
        );
    }
    let n = 20;
    let soft_state = SoftRows { state: vec![0], ..SoftRows::default() };
    let soft_inputs = SoftRows { state: vec![0], input: vec![0, 1, 2, 3], ..SoftRows::default() };
    let variants = [
        ("no floor", benchmark_qp(n)),
        ("hard floor", floored_qp(n, SoftRows::default())),
        ("soft floor", floored_qp(n, soft_state)),
        ("soft floor and inputs", floored_qp(n, soft_inputs)),
    ];
    println!("\n| QP (N = {n}) | IPM iterations | median us | p99 us | median us per stage | largest slack |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (name, qp) in variants {
        let mut engine = cold_riccati_for(qp.dims.clone());
        let mut sol = OcpQpSolution::new(&qp.dims);
        if let Err(e) = engine.solve(&qp, &mut sol) {
            println!("| {name} | - | - | - | - | {e} |");
            continue;
        }
        let (times, it) = time_solves(&mut engine, &qp, 1000);
        println!(
            "| {name} | {it} | {:.1} | {:.1} | {:.2} | {:.3} |",
            quantile_us(&times, 0.5),
            quantile_us(&times, 0.99),
            quantile_us(&times, 0.5) / n as f64,
            sol.max_slack()
        );
    }
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    criterion_benches(&mut criterion);
    criterion.final_summary();
    // Only under `cargo bench`: criterion's test mode (`cargo test --benches`)
    // passes `--test` and should stay quick.
    if !std::env::args().any(|a| a == "--test") {
        percentile_report();
    }
}
