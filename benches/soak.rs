//! Soak: a million RTI control steps on the benchmark circle (flown again
//! and again from a cold start, the model as the plant) through the
//! runtime's Controller,
//! with the resident memory sampled every 10 000 steps. Fails if any step
//! fails or the memory grows after the warm-up.
//!
//!     cargo bench --bench soak                       # 1e6 steps, about 2 minutes
//!     KESTREL_SOAK_STEPS=100000 cargo bench --bench soak

use std::time::Instant;

use kestrel::Model;
use kestrel::control::{Controller, ControllerSettings};
use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::SqpSettings;
use kestrel_app::benchmark::{QuadrotorOcpConfig, benchmark_references, reference_signal};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use kestrel_app::report::percentile;
use kestrel_app::spec::BenchmarkSpec;

const CONTROL_PERIOD: f64 = 0.01;
const SAMPLE_EVERY: usize = 10_000;

/// Resident set size in bytes (Linux: `/proc/self/statm`, in pages).
fn rss_bytes() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // `cargo bench` passes `--bench`; nothing else is expected.
    let steps: usize = std::env::var("KESTREL_SOAK_STEPS").ok().and_then(|v| v.parse().ok()).unwrap_or(1_000_000);
    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let circle = spec.trajectory("circle")?;
    let lap = circle.duration();
    let solver =
        quadrotor::Solver::with_riccati_settings(config.build()?, SqpSettings::default(), RiccatiSettings::realtime())?;
    let hover = SVector::from(config.hover_input());
    let mut controller = Controller::new(solver, ControllerSettings::rti(CONTROL_PERIOD, hover))?;
    let mut references = benchmark_references(hover[quadrotor::input::FZ])?;
    let mut x = SVector::<f64, 13>::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&circle.sample(0.0).r);
    x[quadrotor::state::QW] = 1.0;
    controller.reset(&x, &hover)?;
    let start = x;
    let params = Quadrotor::default_parameters();
    let mut plant = quadrotor::Kernels::new()?;

    let mut rss = Vec::with_capacity(steps / SAMPLE_EVERY + 1);
    // Written in full now (NaN, not zero: zero pages would be mapped lazily),
    // so that filling it in does not show up as growth.
    let mut step_ms = vec![f64::NAN; steps];
    let (mut failed, mut worst_error) = (0usize, 0.0f64);
    let started = Instant::now();
    for (step, time_ms) in step_ms.iter_mut().enumerate() {
        // Lap after lap: each one is a new flight from the start, cold-started.
        let t = (step as f64 * CONTROL_PERIOD) % lap;
        if step > 0 && t < 0.5 * CONTROL_PERIOD {
            x = start;
            controller.reset(&x, &hover)?;
        }
        let h = config.step;
        let began = Instant::now();
        references.fill(controller.begin_step()?, |k| t + k as f64 * h, reference_signal(&circle))?;
        controller.prepare();
        let control = controller.feedback(x.as_slice());
        *time_ms = began.elapsed().as_secs_f64() * 1e3;
        failed += usize::from(control.result.is_err());
        x = plant.rk4(&x, &control.u, &params, CONTROL_PERIOD)?;
        let q = x.fixed_rows::<4>(quadrotor::state::QW).normalize();
        x.fixed_rows_mut::<4>(quadrotor::state::QW).copy_from(&q);
        worst_error = worst_error.max((x.fixed_rows::<3>(0) - circle.sample(t + CONTROL_PERIOD).r).norm());
        if step % SAMPLE_EVERY == 0 {
            rss.push(rss_bytes().unwrap_or(0));
        }
    }
    let wall = started.elapsed().as_secs_f64();
    step_ms.sort_by(f64::total_cmp);
    // Warm-up: the first tenth of the samples (allocator arenas settle).
    let warm = rss.len() / 10;
    let after_warmup = rss.get(warm).copied().unwrap_or(0);
    let peak = rss.iter().copied().max().unwrap_or(0);
    let last = rss.last().copied().unwrap_or(0);
    println!(
        "soak: {steps} RTI steps in {wall:.1} s; step ms p50 {:.3} p99 {:.3} max {:.3}; {failed} failed; max position error {worst_error:.4} m",
        percentile(&step_ms, 50.0),
        percentile(&step_ms, 99.0),
        step_ms.last().copied().unwrap_or(0.0)
    );
    println!(
        "soak: RSS {:.2} MB after warm-up, {:.2} MB at the end, {:.2} MB peak ({} samples, every {SAMPLE_EVERY} steps)",
        after_warmup as f64 / 1e6,
        last as f64 / 1e6,
        peak as f64 / 1e6,
        rss.len()
    );
    // Everything the loop keeps is allocated before it; beyond 1 MB of
    // growth (allocator noise) is a leak.
    if failed > 0 || peak > after_warmup + (1 << 20) {
        return Err(format!("soak failed: {failed} failed steps, RSS grew from {after_warmup} to {peak} bytes").into());
    }
    Ok(())
}
