//! The `kestrel` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use nalgebra::SVector;
use serde::Serialize;

use kestrel::benchmark::{NY, NY_E, QuadrotorOcpConfig};
use kestrel::instance::Instance;
use kestrel::models::quadrotor;
use kestrel::spec::BenchmarkSpec;
use kestrel::sqp::{SqpSettings, SqpStatus};

#[derive(Parser)]
#[command(name = "kestrel", version, about = "Code-generated NMPC: solve and fly the quadrotor benchmark")]
struct Cli {
    /// Benchmark spec (default: the built-in copy of quadrotor.toml).
    #[arg(long, global = true)]
    spec: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve one OCP instance (JSON in the format of data/benchmark/reference/).
    Solve {
        /// Instance file: x0, yref, yref_e and optional W_diag, W_e_diag, lbu, ubu, step, N.
        instance: PathBuf,
        /// SQP to convergence, or one RTI iteration from the hover guess.
        #[arg(long, value_enum, default_value_t = SolverKind::Sqp)]
        solver: SolverKind,
        /// QP engine.
        #[arg(long, value_enum, default_value_t = QpKind::Clarabel)]
        qp: QpKind,
        /// KKT tolerance of the SQP.
        #[arg(long, default_value_t = 1e-6)]
        tol: f64,
        /// Iteration limit of the SQP.
        #[arg(long, default_value_t = 100)]
        max_iter: usize,
        /// Write the result here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum SolverKind {
    Sqp,
    Rti,
}

#[derive(Clone, Copy, ValueEnum)]
enum QpKind {
    Clarabel,
}

/// What `kestrel solve` writes.
#[derive(Serialize)]
struct SolveOutput {
    x0: Vec<f64>,
    yref: Vec<Vec<f64>>,
    yref_e: Vec<f64>,
    #[serde(rename = "X")]
    x: Vec<Vec<f64>>,
    #[serde(rename = "U")]
    u: Vec<Vec<f64>>,
    cost: f64,
    kkt_residual: f64,
    status: &'static str,
    sqp_iterations: usize,
    qp_iterations: usize,
    solve_ms: f64,
    qp_engine: &'static str,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("kestrel: error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let spec = match &cli.spec {
        Some(path) => BenchmarkSpec::load(path).map_err(|e| e.to_string())?,
        None => BenchmarkSpec::builtin(),
    };
    match cli.command {
        Command::Solve { instance, solver, qp: QpKind::Clarabel, tol, max_iter, out } => {
            solve(&spec, &instance, solver, tol, max_iter, out.as_deref())
        }
    }
}

fn fixed<const N: usize>(field: &str, values: &[f64]) -> Result<[f64; N], String> {
    values.try_into().map_err(|_| format!("field `{field}` has length {}, expected {N}", values.len()))
}

fn solve(
    spec: &BenchmarkSpec,
    path: &Path,
    kind: SolverKind,
    tol: f64,
    max_iter: usize,
    out: Option<&Path>,
) -> Result<(), String> {
    let instance = Instance::load(path).map_err(|e| e.to_string())?;
    let at = |e: String| format!("{}: {e}", path.display());
    let mut config = QuadrotorOcpConfig::from_spec(spec);
    config.horizon = instance.horizon();
    if let Some(step) = instance.step {
        config.step = step;
    }
    if let Some(w) = &instance.w_diag {
        config.w_diag = fixed::<NY>("W_diag", w).map_err(at)?;
    }
    if let Some(w) = &instance.w_e_diag {
        config.w_e_diag = fixed::<NY_E>("W_e_diag", w).map_err(at)?;
    }
    if let Some(b) = &instance.lbu {
        config.lbu = fixed("lbu", b).map_err(at)?;
    }
    if let Some(b) = &instance.ubu {
        config.ubu = fixed("ubu", b).map_err(at)?;
    }
    let mut ocp = config.build().map_err(|e| at(e.to_string()))?;
    ocp.set_x0(&instance.x0).map_err(|e| at(e.to_string()))?;
    for (k, y) in instance.yref.iter().enumerate() {
        ocp.set_yref(k, y).map_err(|e| at(e.to_string()))?;
    }
    ocp.set_yref_e(&instance.yref_e).map_err(|e| at(e.to_string()))?;
    let settings = SqpSettings { max_iter, ..SqpSettings::default() }.with_tolerance(tol);
    let mut solver = quadrotor::Solver::with_clarabel(ocp, settings).map_err(|e| e.to_string())?;
    let mut hover = SVector::<f64, { quadrotor::NX }>::zeros();
    hover.fixed_rows_mut::<3>(0).copy_from_slice(&instance.x0[..3]);
    hover[quadrotor::state::QW] = 1.0;
    solver.set_constant_guess(&hover, &SVector::from(config.hover_input())).map_err(|e| e.to_string())?;
    let report = match kind {
        SolverKind::Sqp => solver.solve(),
        SolverKind::Rti => solver.prepare().and_then(|_| solver.feedback(&instance.x0)),
    }
    .map_err(|e| e.to_string())?;
    let output = SolveOutput {
        x0: instance.x0.clone(),
        yref: instance.yref.clone(),
        yref_e: instance.yref_e.clone(),
        x: solver.states().iter().map(|x| x.as_slice().to_vec()).collect(),
        u: solver.inputs().iter().map(|u| u.as_slice().to_vec()).collect(),
        cost: solver.cost(),
        kkt_residual: report.residuals.max(),
        status: match report.status {
            SqpStatus::Converged => "converged",
            SqpStatus::MaxIterations => "max_iterations",
            SqpStatus::RtiStep => "rti_step",
        },
        sqp_iterations: report.sqp_iterations,
        qp_iterations: report.qp_iterations,
        solve_ms: report.timings.total.as_secs_f64() * 1e3,
        qp_engine: solver.engine_name(),
    };
    let json = serde_json::to_string_pretty(&output).map_err(|e| e.to_string())?;
    match out {
        Some(file) => std::fs::write(file, json + "\n").map_err(|e| format!("cannot write {}: {e}", file.display()))?,
        None => println!("{json}"),
    }
    eprintln!(
        "kestrel solve: {} after {} SQP iterations ({} QP iterations), KKT residual {:.2e}, cost {:.10e}, {:.2} ms",
        output.status, output.sqp_iterations, output.qp_iterations, output.kkt_residual, output.cost, output.solve_ms
    );
    Ok(())
}
