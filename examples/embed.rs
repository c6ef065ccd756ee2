//! The smallest embedding of the generated solver in an application: build
//! the benchmark OCP, wrap the solver in the runtime's `Controller` (cold
//! start, shift, clipping, fallback) and fill the references by name, then
//! run RTI (prepare before the measurement arrives, feedback after) at
//! 100 Hz on a hover-to-circle reference, with the model itself as the
//! plant. Prints the median and p99 phase times.
//!
//!     cargo run --release --example embed [clarabel|riccati]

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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let engine = std::env::args().nth(1).unwrap_or_else(|| "riccati".into());
    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let circle = spec.trajectory("circle")?;
    let ocp = config.build()?;
    let solver = match engine.as_str() {
        "clarabel" => quadrotor::Solver::with_clarabel(ocp, SqpSettings::default())?,
        _ => quadrotor::Solver::with_riccati_settings(ocp, SqpSettings::default(), RiccatiSettings::realtime())?,
    };
    let hover = SVector::from(config.hover_input());
    let mut controller = Controller::new(solver, ControllerSettings::rti(CONTROL_PERIOD, hover))?;

    // Stage references on y = [x; u], terminal on [r; q], filled by name
    // from the trajectory (position, velocity, attitude); the hover thrust
    // is the input reference.
    let mut references = benchmark_references(hover[quadrotor::input::FZ])?;

    // Start at rest on the reference, level, hovering.
    let mut x = SVector::<f64, { quadrotor::NX }>::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&circle.sample(0.0).r);
    x[quadrotor::state::QW] = 1.0;
    controller.reset(&x, &hover)?;

    let params = Quadrotor::default_parameters();
    let mut plant = quadrotor::Kernels::new()?;
    let (mut prepare_ms, mut feedback_ms, mut worst_error) = (Vec::new(), Vec::new(), 0.0f64);
    let (mut prepare_qp_iterations, mut qp_iterations, mut failed) = (0usize, 0usize, 0usize);
    for step in 0..1200 {
        let t = step as f64 * CONTROL_PERIOD;
        let h = config.step;
        references.fill(controller.begin_step()?, |k| t + k as f64 * h, reference_signal(&circle))?;

        let started = Instant::now();
        prepare_qp_iterations += controller.prepare().map_or(0, |r| r.qp_iterations);
        prepare_ms.push(started.elapsed().as_secs_f64() * 1e3);
        let started = Instant::now();
        let control = controller.feedback(x.as_slice());
        feedback_ms.push(started.elapsed().as_secs_f64() * 1e3);
        match &control.result {
            Ok(report) => qp_iterations += report.qp_iterations,
            Err(_) => failed += 1,
        }
        // Plant: 10 RK4 steps of 1 ms with the input held, |q| re-normalised.
        for _ in 0..10 {
            x = plant.rk4(&x, &control.u, &params, 1e-3)?;
            let q = x.fixed_rows::<4>(quadrotor::state::QW).normalize();
            x.fixed_rows_mut::<4>(quadrotor::state::QW).copy_from(&q);
        }
        worst_error = worst_error.max((x.fixed_rows::<3>(0) - circle.sample(t + CONTROL_PERIOD).r).norm());
    }
    prepare_ms.sort_by(f64::total_cmp);
    feedback_ms.sort_by(f64::total_cmp);
    println!(
        "{engine}: prepare p50 {:.3} ms p99 {:.3} ms; feedback p50 {:.3} ms p99 {:.3} ms; max position error {:.4} m; QP iterations per step {:.2} in prepare, {:.2} in feedback; {failed} failed steps",
        percentile(&prepare_ms, 50.0),
        percentile(&prepare_ms, 99.0),
        percentile(&feedback_ms, 50.0),
        percentile(&feedback_ms, 99.0),
        worst_error,
        prepare_qp_iterations as f64 / prepare_ms.len() as f64,
        qp_iterations as f64 / feedback_ms.len() as f64
    );
    Ok(())
}
