//! The smallest embedding of the generated solver in an application: build
//! the benchmark OCP, then run RTI (prepare before the measurement arrives,
//! feedback after) at 100 Hz on a hover-to-circle reference, with the
//! model itself as the plant. Prints the median and p99 phase times.
//!
//!     cargo run --release --example embed [clarabel|riccati]

use std::time::Duration;

use kestrel::Model;
use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::SqpSettings;
use kestrel_app::benchmark::QuadrotorOcpConfig;
use kestrel_app::models::quadrotor::{self, Quadrotor};
use kestrel_app::spec::BenchmarkSpec;

fn percentile(times: &mut [Duration], q: f64) -> f64 {
    times.sort();
    times[((times.len() - 1) as f64 * q).round() as usize].as_secs_f64() * 1e3
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let engine = std::env::args().nth(1).unwrap_or_else(|| "riccati".into());
    let spec = BenchmarkSpec::builtin();
    let config = QuadrotorOcpConfig::from_spec(&spec);
    let circle = spec.trajectory("circle")?;
    let ocp = config.build()?;
    let mut solver = match engine.as_str() {
        "clarabel" => quadrotor::Solver::with_clarabel(ocp, SqpSettings::default())?,
        _ => quadrotor::Solver::with_riccati_settings(ocp, SqpSettings::default(), RiccatiSettings::realtime())?,
    };

    // Start at rest on the reference, level, hovering.
    let mut x = SVector::<f64, { quadrotor::NX }>::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&circle.sample(0.0).r);
    x[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&x, &SVector::from(config.hover_input()))?;

    let params = Quadrotor::default_parameters();
    let mut plant = quadrotor::Kernels::new()?;
    let (mut prepare, mut feedback, mut worst_error) = (Vec::new(), Vec::new(), 0.0f64);
    let (mut prepare_qp_iterations, mut qp_iterations) = (0usize, 0usize);
    let mut yref = [0.0; 17];
    for step in 0..1200 {
        let t = step as f64 * 0.01;
        // References over the horizon (numbers only: no rebuild).
        let ocp = solver.ocp_mut();
        for k in 0..config.horizon {
            let p = circle.sample(t + k as f64 * config.step);
            yref[..3].copy_from_slice(p.r.as_slice());
            yref[3..6].copy_from_slice(p.v.as_slice());
            yref[6] = 1.0;
            yref[13..].copy_from_slice(&config.hover_input());
            ocp.set_yref(k, &yref)?;
        }
        let end = circle.sample(t + config.horizon as f64 * config.step).r;
        ocp.set_yref_e(&[end.x, end.y, end.z, 1.0, 0.0, 0.0, 0.0])?;

        let prepared = solver.prepare()?;
        prepare.push(prepared.timings.total);
        prepare_qp_iterations += prepared.qp_iterations;
        let report = solver.feedback(x.as_slice())?;
        feedback.push(report.timings.total);
        qp_iterations += report.qp_iterations;
        let u = *solver.u0();
        // Plant: 10 RK4 steps of 1 ms with the input held, |q| re-normalised.
        for _ in 0..10 {
            x = plant.rk4(&x, &u, &params, 1e-3)?;
            let q = x.fixed_rows::<4>(quadrotor::state::QW).normalize();
            x.fixed_rows_mut::<4>(quadrotor::state::QW).copy_from(&q);
        }
        worst_error = worst_error.max((x.fixed_rows::<3>(0) - circle.sample(t + 0.01).r).norm());
        solver.shift_with_prediction(0.01)?;
    }
    println!(
        "{engine}: prepare p50 {:.3} ms p99 {:.3} ms; feedback p50 {:.3} ms p99 {:.3} ms; max position error {:.4} m; QP iterations per step {:.2} in prepare, {:.2} in feedback",
        percentile(&mut prepare, 0.5),
        percentile(&mut prepare, 0.99),
        percentile(&mut feedback, 0.5),
        percentile(&mut feedback, 0.99),
        worst_error,
        prepare_qp_iterations as f64 / prepare.len() as f64,
        qp_iterations as f64 / feedback.len() as f64
    );
    Ok(())
}
