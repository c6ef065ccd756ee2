//! The closed loop of `kestrel track <scenario> --plant rk4` (the same
//! controller, references, warm start and plant, step for step), with the
//! solver calls in two functions of their own that are never inlined:
//! `solver_instructions::solver_prepare` (RTI preparation) and
//! `solver_instructions::solver_feedback` (RTI feedback, or SQP to
//! convergence). Under callgrind, collection toggled on exactly these two
//! counts the instructions of the solver and nothing else:
//!
//!     valgrind --tool=callgrind --collect-atstart=no \
//!       --toggle-collect='solver_instructions::solver_prepare' \
//!       --toggle-collect='solver_instructions::solver_feedback' \
//!       target/release/examples/solver_instructions --scenario circle --mode rti --steps 100
//!
//! `bench/acados/run instructions` does this for both sides. Prints one JSON
//! object (steps, RMSE of the flown part, iterations) on stdout.
//!
//!     cargo run --release --example solver_instructions -- [--spec FILE] [--scenario NAME]
//!         [--mode rti|sqp] [--ocp nominal|constrained] [--steps N]

use std::path::PathBuf;

use kestrel::control::{Control, Controller, ControllerSettings, Mode};
use kestrel::nalgebra::SVector;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel_app::benchmark::{
    ConstrainedOcpConfig, benchmark_references, normalise_attitude, reference_point, reference_signal,
};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use kestrel_app::sim::plant::{Plant, Rk4Plant, rest_state};
use kestrel_app::sim::scenario::resolve;
use kestrel_app::sim::{ClosedLoopConfig, NodeClock, SolverMode};
use kestrel_app::spec::BenchmarkSpec;

type QuadController = Controller<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>;

/// RTI preparation (a no-op in SQP mode); returns the QP iterations of the
/// speculative solve.
#[inline(never)]
fn solver_prepare(controller: &mut QuadController) -> usize {
    controller.prepare().map_or(0, |r| r.qp_iterations)
}

/// RTI feedback, or SQP to convergence, for the measured state.
#[inline(never)]
fn solver_feedback(controller: &mut QuadController, x: &[f64]) -> Control<{ quadrotor::NU }> {
    controller.feedback(x)
}

struct Args {
    spec: Option<PathBuf>,
    scenario: String,
    mode: SolverMode,
    constrained: bool,
    steps: Option<usize>,
}

fn parse_args() -> Result<Args, String> {
    let mut args =
        Args { spec: None, scenario: "circle".into(), mode: SolverMode::Rti, constrained: false, steps: None };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--spec" => args.spec = Some(PathBuf::from(value()?)),
            "--scenario" => args.scenario = value()?,
            "--mode" => {
                args.mode = match value()?.as_str() {
                    "rti" => SolverMode::Rti,
                    "sqp" => SolverMode::Sqp,
                    other => return Err(format!("--mode rti|sqp, got {other}")),
                }
            }
            "--ocp" => {
                args.constrained = match value()?.as_str() {
                    "nominal" => false,
                    "constrained" => true,
                    other => return Err(format!("--ocp nominal|constrained, got {other}")),
                }
            }
            "--steps" => args.steps = Some(value()?.parse().map_err(|e| format!("--steps: {e}"))?),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(args)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = parse_args()?;
    let given = args.spec.as_deref().map(BenchmarkSpec::load).transpose()?;
    let (spec, scenarios, _) = resolve(given.as_ref(), &args.scenario, None)?;
    let sc = scenarios.first().ok_or("no scenario")?;
    let config = ClosedLoopConfig::from_spec(&spec, args.mode);
    let ocp = if args.constrained {
        ConstrainedOcpConfig { base: config.ocp.clone(), ..ConstrainedOcpConfig::from_spec(&spec)? }.build()?
    } else {
        config.ocp.build()?
    };
    // As `kestrel track --qp riccati`: the engine's real-time tolerances.
    let solver = quadrotor::Solver::with_riccati_settings(ocp, config.sqp_settings(), RiccatiSettings::realtime())?;

    let dt = config.control_period;
    let clock = NodeClock::new(solver.ocp(), dt);
    let time_at = |i: usize, k: usize| clock.at(i, k);
    let traj = &sc.trajectory;
    let hover = SVector::from(config.ocp.hover_input());
    let mode = match args.mode {
        SolverMode::Rti => Mode::Rti,
        SolverMode::Sqp => Mode::Sqp,
    };
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &traj.start())?;
    let x_start = plant.state();
    let mut controller = Controller::new(solver, ControllerSettings { mode, control_period: dt, safe_input: hover })?;
    controller.reset(&rest_state(&x_start.fixed_rows::<3>(0).into_owned()), &hover)?;
    let mut references = benchmark_references(hover[quadrotor::input::FZ])?;

    let m = config.control_steps(sc.duration)?;
    let steps = args.steps.map_or(m, |s| s.min(m));
    let error_at = |i: usize, x: &SVector<f64, { quadrotor::NX }>| {
        (x.fixed_rows::<3>(0) - reference_point(traj, time_at(i, 0)).0).norm()
    };
    let mut squared_error = error_at(0, &x_start).powi(2);
    let (mut sqp_iterations, mut qp_iterations, mut failed) = (0usize, 0usize, 0usize);
    for i in 0..steps {
        let mut x = plant.measurement();
        normalise_attitude(x.as_mut_slice()).map_err(|e| e.describe("the measured state"))?;
        let ocp = controller.begin_step()?;
        references.fill(ocp, |k| time_at(i, k), reference_signal(traj))?;
        let prepare_qp_iterations = solver_prepare(&mut controller);
        let control = solver_feedback(&mut controller, x.as_slice());
        match &control.result {
            Ok(report) => {
                sqp_iterations += report.sqp_iterations;
                qp_iterations += report.qp_iterations + prepare_qp_iterations;
            }
            Err(_) => failed += 1,
        }
        plant.advance(&control.u, dt, &sc.disturbance)?;
        squared_error += error_at(i + 1, &plant.state()).powi(2);
    }
    let rmse = (squared_error / (steps + 1) as f64).sqrt();
    println!(
        "{{\"scenario\": \"{}\", \"mode\": \"{}\", \"ocp\": \"{}\", \"steps\": {steps}, \"rmse_norm_m\": {rmse:e}, \
         \"sqp_iterations_mean\": {}, \"qp_iterations_mean\": {}, \"failed_steps\": {failed}}}",
        sc.name,
        args.mode,
        if args.constrained { "constrained" } else { "nominal" },
        sqp_iterations as f64 / steps as f64,
        qp_iterations as f64 / steps as f64,
    );
    Ok(())
}
