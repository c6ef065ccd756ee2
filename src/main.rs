//! The `kestrel` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};

use indicatif::{ProgressBar, ProgressStyle};
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{HessianApproximation, SqpSettings, SqpStatus};
use kestrel_app::instance::Instance;
use kestrel_app::models::quadrotor;
use kestrel_app::report::{self, Summary};
use kestrel_app::sim::closed_loop::check_tilt_limit;
use kestrel_app::sim::governor::GovernorSettings;
use kestrel_app::sim::scenario::{self, OcpVariant, PlantKind, Scenario};
use kestrel_app::sim::{
    ClosedLoopConfig, Disturbance, EstimatorKind, PhysicsSettings, SolverMode, build_scenario_plant, fly,
};
use kestrel_app::sim::{faults, recorder};
use kestrel_app::spec::{BenchmarkSpec, parse_stage_steps};
use kestrel_app::sweep::{self, FlightSettings, MonteCarloHeader, MonteCarloPlan, MonteCarloSummary, Randomisation};

#[derive(Parser)]
#[command(name = "kestrel", version, about = "Code-generated NMPC: solve and fly the quadrotor benchmark")]
struct Cli {
    /// Benchmark spec (default: the built-in copy of quadrotor.toml); scenario files without a `spec` key fly
    /// with it (one with a `spec` key of its own is refused beside it)
    #[arg(long, global = true)]
    spec: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve one OCP instance (JSON in the format of data/benchmark/reference/).
    Solve {
        /// Instance file: x0, yref, yref_e and optional W_diag, W_e_diag, lbu,
        /// ubu, step, N; a flight recorder's file also carries the
        /// parameters, settings, initial guess and the solver state the step
        /// started from (multipliers, QP warm start), and solves as recorded.
        instance: PathBuf,
        /// SQP to convergence, or one RTI iteration from the hover guess
        /// (default: the file's `settings.mode`, else sqp).
        #[arg(long, value_enum)]
        solver: Option<SolverKind>,
        /// QP engine (default: the file's `settings.qp`, else riccati).
        #[arg(long, value_enum)]
        qp: Option<QpKind>,
        /// KKT tolerance of the SQP (default: the file's, else 1e-6).
        #[arg(long)]
        tol: Option<f64>,
        /// Iteration limit of the SQP (default: the file's, else 100).
        #[arg(long)]
        max_iter: Option<usize>,
        /// Write the result here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Which OCP: the benchmark's, or its constrained variant (exact
        /// rotor limits, soft tilt limit, soft floor; data/benchmark/constrained.toml);
        /// default: constrained when the file has `constrained`, else nominal.
        #[arg(long, value_enum)]
        ocp: Option<OcpKind>,
        /// Hessian of the SQP's QPs: Gauss-Newton, exact (with the dynamics'
        /// and the constraints' curvature; fewer iterations when many bounds
        /// are active), or adaptive (Gauss-Newton until it stalls, then
        /// exact); default: the file's, else adaptive.
        #[arg(long, value_enum)]
        hessian: Option<HessianKind>,
    },
    /// Fly one scenario in closed loop: prints the summary table, writes a
    /// CSV log, plots and (with --json) the run summary.
    Track {
        /// A built-in scenario (line, circle, lemniscate, wind, infeasible:
        /// the spec's [trajectory.*] sections) or a scenario file (.toml).
        scenario: String,
        /// SQP to convergence or RTI (one QP per step, prepare + feedback);
        /// default: the scenario file's `solver`, else rti.
        #[arg(long, value_enum)]
        solver: Option<SolverKind>,
        /// Plant; default: the scenario file's `plant`, else rk4.
        #[arg(long, value_enum)]
        plant: Option<PlantArg>,
        /// Output folder for the CSV log and the plots (default
        /// out/<scenario>-<solver>-<plant>/, or the next free
        /// out/<scenario>-<solver>-<plant>-2/ ... when that one holds an
        /// earlier run; with several runs, one subfolder each).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the run summary as JSON here (an array for several runs).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Replace the CSV, JSON and PNG files of an earlier run in a
        /// non-empty output folder (without it such a folder is refused, so
        /// that two runs never mix).
        #[arg(long)]
        force: bool,
        /// Wind force in m g for the wind scenario (default: each recorded
        /// fraction of the spec in turn).
        #[arg(long)]
        wind_fraction: Option<f64>,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// QP engine of the controller.
        #[arg(long, value_enum, default_value_t = QpKind::Riccati)]
        qp: QpKind,
        /// Wall-clock budget of each SQP solve in ms: a step that spends it
        /// flies the best iterate so far and is counted in the "time limit"
        /// column; default: the scenario file's `sqp_budget_ms`, else none.
        #[arg(long, visible_alias = "time-budget-ms")]
        sqp_budget_ms: Option<f64>,
        /// SQP iterations per step: a step that reaches the limit flies its
        /// last iterate and is counted in the "it. limit" column; default:
        /// the scenario file's `sqp_max_iter`, else the spec's.
        #[arg(long)]
        max_iter: Option<usize>,
        /// Which OCP the controller solves (the constrained variant's runs
        /// go to out/<scenario>-constrained-<solver>-<plant>/); default: the
        /// scenario file's `ocp`, else nominal.
        #[arg(long, value_enum)]
        ocp: Option<OcpKind>,
        /// Hessian of the controller's QPs (as for `solve`; RTI steps use
        /// Gauss-Newton unless it is `exact`); default: the scenario file's
        /// `hessian`, else adaptive.
        #[arg(long, value_enum)]
        hessian: Option<HessianKind>,
        /// Reference governor: `on` slows the reference's clock when the
        /// vehicle cannot keep up, so that it flies the whole path as fast as
        /// it can instead of cutting corners (the run lasts until the slowed
        /// clock reaches the end, at most 4 times as long); default: the
        /// scenario file's `governor`, else off.
        #[arg(long, value_enum)]
        governor: Option<OnOff>,
        /// Disturbance estimator: `ekf` estimates the external force and
        /// torque from the measured state and gives the OCP the estimate
        /// at every step; default: the scenario file's `estimator`, else none.
        #[arg(long, value_enum)]
        estimator: Option<EstimatorArg>,
        /// The constrained OCP's tilt limit in degrees, for this flight
        /// only (default: the scenario file's `tilt_max_deg`, else
        /// constrained.toml's 60). Holding a horizontal force F takes a
        /// steady tilt of atan(F / m g): 60 degrees at 1.73 m g.
        #[arg(long)]
        tilt_max_deg: Option<f64>,
        /// A non-uniform OCP grid in place of the spec's, as interval
        /// lengths in s, each optionally `COUNTxLENGTH`: `2x0.01,20x0.05` is
        /// two 10 ms intervals, then twenty of 50 ms (a 1.02 s horizon);
        /// default: the scenario file's `stage_steps`, else the spec's grid.
        #[arg(long, value_parser = stage_steps_arg)]
        stage_steps: Option<StageSteps>,
        /// SQP with the backtracking line search (`on`) or full steps (`off`,
        /// as the benchmark's acados SQP): with `--max-iter` or
        /// `--sqp-budget-ms`, a solve stopped early then flies an iterate that
        /// improved at every iteration; default: the scenario file's
        /// `line_search`, else off.
        #[arg(long, value_enum)]
        line_search: Option<OnOff>,
        /// Levenberg-Marquardt damping λ >= 0 of every QP step (acados'
        /// `levenberg_marquardt`: h_k λ on each stage's Hessian diagonal):
        /// keeps RTI from overshooting on fine grids, where the cost leaves
        /// the body rates almost free; default: the scenario file's
        /// `levenberg_marquardt`, else 0 (off).
        #[arg(long, value_parser = levenberg_marquardt_arg)]
        levenberg_marquardt: Option<f64>,
        /// The estimator's innovation gate, a threshold of the normalised
        /// innovation squared (e.g. 20): a quiet force estimate under sensor
        /// noise that still learns a sudden wind within a step or two;
        /// default: the scenario file's `estimator_gate`, else none.
        #[arg(long, value_parser = estimator_gate_arg)]
        estimator_gate: Option<f64>,
    },
    /// Monte Carlo: fly one scenario many times under randomised wind, mass
    /// and inertia error, initial offset (and with --sensor-noise, noise on
    /// the physics plant's measurements) on all cores; prints the success
    /// rate and the percentiles of the errors and solve times, writes the
    /// runs (CSV), the summary (JSON) and their distributions (PNG).
    Sweep {
        /// A built-in scenario or a scenario file (.toml), as for `track`.
        scenario: String,
        /// Number of runs.
        #[arg(long, default_value_t = 32)]
        runs: usize,
        /// Seed: the same seed draws the same runs, whatever the threads.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// SQP or RTI (default: the scenario file's `solver`, else rti).
        #[arg(long, value_enum)]
        solver: Option<SolverKind>,
        /// Plant (default: the scenario file's `plant`, else rk4).
        #[arg(long, value_enum)]
        plant: Option<PlantArg>,
        /// Disturbance estimator (default: the scenario file's, else none).
        #[arg(long, value_enum)]
        estimator: Option<EstimatorArg>,
        /// Worker threads (default: the available cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Largest wind force (m g), from a uniform horizontal direction.
        #[arg(long, default_value_t = 0.5)]
        wind_max: f64,
        /// Relative mass error of the plant (uniform in [1 - e, 1 + e]).
        #[arg(long, default_value_t = 0.2)]
        mass_error: f64,
        /// Relative error of each principal inertia of the plant.
        #[arg(long, default_value_t = 0.3)]
        inertia_error: f64,
        /// Radius of the initial position offset (m).
        #[arg(long, default_value_t = 0.1)]
        initial_offset: f64,
        #[command(flatten)]
        effects: PlantEffects,
        #[command(flatten)]
        output: Output,
    },
    /// Fly the line under a constant wind along x at each fraction of the
    /// weight, with and without the disturbance estimator, beside the acados
    /// anchor; prints the table and plots max and final error against the wind.
    WindSweep {
        /// SQP or RTI.
        #[arg(long, value_enum, default_value_t = SolverKind::Rti)]
        solver: SolverKind,
        /// Plant.
        #[arg(long, value_enum, default_value_t = PlantArg::Rk4)]
        plant: PlantArg,
        /// Wind forces in m g (comma-separated; default: the spec's recorded
        /// and extended fractions).
        #[arg(long, value_delimiter = ',')]
        fractions: Vec<f64>,
        /// Worker threads (default: the available cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Which OCP the controller solves: the constrained variant has the
        /// exact rotor limits, so that the estimator is never told of thrust
        /// the rotors cannot give.
        #[arg(long, value_enum, default_value_t = OcpKind::Nominal)]
        ocp: OcpKind,
        /// The wind starts at this time (s) instead of at 0: on the physics
        /// plant, after take-off (the line starts on the ground, where a
        /// wind above the friction, 0.8 m g, drags the vehicle).
        #[arg(long)]
        wind_from: Option<f64>,
        /// The constrained OCP's tilt limit in degrees, for this flight
        /// only (default: constrained.toml's 60). Holding a horizontal force
        /// F takes a steady tilt of atan(F / m g): 60 degrees at 1.73 m g.
        #[arg(long)]
        tilt_max_deg: Option<f64>,
        /// A non-uniform OCP grid for every wind, as for `track`
        /// (`2x0.01,20x0.05`); default: the spec's grid.
        #[arg(long, value_parser = stage_steps_arg)]
        stage_steps: Option<StageSteps>,
        /// Levenberg-Marquardt damping for every wind, as for `track`;
        /// default 0 (off).
        #[arg(long, value_parser = levenberg_marquardt_arg)]
        levenberg_marquardt: Option<f64>,
        #[command(flatten)]
        effects: PlantEffects,
        #[command(flatten)]
        output: Output,
    },
    /// Fly every built-in scenario with both solvers and print one summary
    /// table (Markdown).
    Bench {
        /// Write all run summaries as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only these scenarios (comma-separated built-in names).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Only these solvers (comma-separated: sqp, rti).
        #[arg(long, value_delimiter = ',', value_enum)]
        solvers: Vec<SolverKind>,
        /// Only these plants (comma-separated: rk4, physics).
        #[arg(long, value_delimiter = ',', value_enum)]
        plants: Vec<PlantArg>,
        /// Also write each run's CSV log (and plots, unless --no-plots)
        /// into DIR/<scenario>-<solver>-<plant>/.
        #[arg(long)]
        out: Option<PathBuf>,
        /// With --out: skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// With --out: replace the files of earlier runs (see `track --force`).
        #[arg(long)]
        force: bool,
        /// QP engine of the controller.
        #[arg(long, value_enum, default_value_t = QpKind::Riccati)]
        qp: QpKind,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PlantArg {
    /// The model itself, RK4 at the plant step (the acados anchor's plant).
    Rk4,
    /// Rigid body (rapier3d) with four rotors clipped to [0, F_max] and ground contact.
    Physics,
}

impl PlantArg {
    fn kind(self) -> PlantKind {
        match self {
            Self::Rk4 => PlantKind::Rk4,
            Self::Physics => PlantKind::Physics,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum EstimatorArg {
    /// The OCP keeps the nominal parameters.
    None,
    /// Extended Kalman filter of the external force and torque.
    Ekf,
    /// A diagnostic: the OCP gets the plant's true external force, as a perfect estimator would.
    Truth,
}

impl EstimatorArg {
    fn kind(self) -> EstimatorKind {
        match self {
            Self::None => EstimatorKind::None,
            Self::Ekf => EstimatorKind::Ekf,
            Self::Truth => EstimatorKind::Truth,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SolverKind {
    Sqp,
    Rti,
}

impl SolverKind {
    fn mode(self) -> SolverMode {
        match self {
            Self::Sqp => SolverMode::Sqp,
            Self::Rti => SolverMode::Rti,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OcpKind {
    /// The benchmark OCP (rotor-box input bounds, nothing else).
    Nominal,
    /// Its constrained variant.
    Constrained,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum HessianKind {
    /// Gauss-Newton: the cost's curvature only.
    GaussNewton,
    /// The exact Hessian of the Lagrangian.
    Exact,
    /// Gauss-Newton until the SQP stalls, then exact.
    Adaptive,
}

impl HessianKind {
    fn of(approximation: HessianApproximation) -> Self {
        match approximation {
            HessianApproximation::GaussNewton => Self::GaussNewton,
            HessianApproximation::Exact => Self::Exact,
            HessianApproximation::Adaptive => Self::Adaptive,
        }
    }

    fn approximation(self) -> HessianApproximation {
        match self {
            Self::GaussNewton => HessianApproximation::GaussNewton,
            Self::Exact => HessianApproximation::Exact,
            Self::Adaptive => HessianApproximation::Adaptive,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum QpKind {
    /// Clarabel (sparse interior point; the reference engine of the tests).
    Clarabel,
    /// The structured Riccati interior-point engine (`kestrel::qp::riccati`).
    Riccati,
}

impl QpKind {
    /// The solver; `realtime` selects the Riccati engine's closed-loop
    /// tolerances (`kestrel solve` keeps the strict ones).
    fn solver(self, ocp: quadrotor::Ocp, settings: SqpSettings, realtime: bool) -> Result<quadrotor::Solver, String> {
        match self {
            Self::Clarabel => quadrotor::Solver::with_clarabel(ocp, settings),
            Self::Riccati if realtime => {
                quadrotor::Solver::with_riccati_settings(ocp, settings, RiccatiSettings::realtime())
            }
            Self::Riccati => quadrotor::Solver::with_riccati(ocp, settings),
        }
        .map_err(|e| e.to_string())
    }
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
    // The spec named on the command line, if any: scenario files without a
    // `spec` key fly with it too.
    let given = cli.spec.as_deref().map(BenchmarkSpec::load).transpose().map_err(|e| e.to_string())?;
    let spec = given.clone().unwrap_or_else(BenchmarkSpec::builtin);
    match cli.command {
        Command::Solve { instance, solver, qp, tol, max_iter, out, ocp, hessian } => {
            solve(&spec, &instance, SolveOptions { kind: solver, qp, tol, max_iter, ocp, hessian }, out.as_deref())
        }
        Command::Track {
            scenario,
            solver,
            plant,
            out,
            json,
            force,
            wind_fraction,
            no_plots,
            qp,
            sqp_budget_ms,
            max_iter,
            ocp,
            hessian,
            governor,
            estimator,
            tilt_max_deg,
            stage_steps,
            line_search,
            levenberg_marquardt,
            estimator_gate,
        } => {
            let sqp_budget =
                sqp_budget_ms.map(scenario::sqp_budget).transpose().map_err(|e| format!("--sqp-budget-ms {e}"))?;
            if max_iter == Some(0) {
                return Err("--max-iter must be at least 1".into());
            }
            let options = RunOptions {
                qp,
                plots: !no_plots,
                announce: true,
                sqp_budget,
                max_iter,
                ocp,
                hessian,
                governor: governor.map(|g| g == OnOff::On),
                estimator: estimator.map(EstimatorArg::kind),
                tilt_max_deg: tilt_max_deg.map(tilt_limit).transpose()?,
                stage_steps: stage_steps.map(|s| s.0),
                line_search: line_search.map(|l| l == OnOff::On),
                levenberg_marquardt,
                estimator_gate,
            };
            let (spec, scenarios, file_solver) =
                scenario::resolve(given.as_ref(), &scenario, wind_fraction).map_err(|e| e.to_string())?;
            let mode = solver.map(SolverKind::mode).or(file_solver).unwrap_or(SolverMode::Rti);
            let plant = plant.map(PlantArg::kind);
            let several = scenarios.len() > 1;
            // Every output place is checked (and made) before the first flight.
            if let Some(file) = &json {
                check_output_file(file)?;
            }
            let mut runs = Vec::new();
            for mut sc in scenarios {
                if let Some(p) = plant {
                    sc.plant = p;
                }
                if sc.faults.as_ref().is_some_and(|f| f.rotor.is_some()) && sc.plant != PlantKind::Physics {
                    return Err(format!(
                        "{}: the scenario's rotor fault needs the physics plant, not --plant {}",
                        sc.name,
                        sc.plant.name()
                    ));
                }
                let ocp = options.ocp_of(&sc);
                check_tilt_limit(ocp == OcpKind::Constrained, options.tilt_of(&sc))
                    .map_err(|e| format!("{}: {e}", sc.name))?;
                let dir = match &out {
                    Some(d) if several => d.join(run_dir_name(&sc, mode, ocp)),
                    Some(d) => d.clone(),
                    // The default place never refuses: an earlier run's
                    // folder is kept and this run gets the next free name.
                    None if force => Path::new("out").join(run_dir_name(&sc, mode, ocp)),
                    None => fresh_dir(&Path::new("out").join(run_dir_name(&sc, mode, ocp))),
                };
                // A run that cannot be flown fails here, before any folder is made.
                ClosedLoopConfig::from_spec(&spec, mode)
                    .control_steps(sc.duration)
                    .map_err(|e| format!("{}: {e}", sc.name))?;
                prepare_output_dir(&dir, force)?;
                runs.push((sc, dir));
            }
            let mut summaries = Vec::new();
            for (sc, dir) in &runs {
                summaries.push(fly_and_write(&spec, sc, mode, &options, Some(dir))?);
            }
            print_tables(&summaries);
            if let Some(file) = json {
                let text = if several {
                    serde_json::to_string_pretty(&summaries)
                } else {
                    serde_json::to_string_pretty(&summaries[0])
                }
                .map_err(|e| e.to_string())?;
                write_text(&file, &text)?;
            }
            Ok(())
        }
        Command::Sweep {
            scenario,
            runs,
            seed,
            solver,
            plant,
            estimator,
            threads,
            wind_max,
            mass_error,
            inertia_error,
            initial_offset,
            effects,
            output,
        } => {
            let ranges = Randomisation {
                wind_max,
                mass_error,
                inertia_error,
                initial_offset,
                sensor_noise: effects.sensor_noise.then_some(SWEEP_SENSOR_NOISE),
            };
            ranges.validate()?;
            let request = SweepRequest {
                runs,
                seed,
                solver,
                plant: plant.map(PlantArg::kind),
                estimator: estimator.map(EstimatorArg::kind),
                threads,
                motor_time_constant: effects.motor_time_constant,
                estimator_motor_time_constant: effects.estimator_motor_time_constant,
                estimator_gate: effects.estimator_gate,
                output,
            };
            monte_carlo_sweep(given.as_ref(), &scenario, &ranges, request)
        }
        Command::WindSweep {
            solver,
            plant,
            fractions,
            threads,
            ocp,
            wind_from,
            tilt_max_deg,
            stage_steps,
            levenberg_marquardt,
            effects,
            output,
        } => {
            let physics = effects.settings(plant.kind())?;
            let estimator_lag = effects.estimator_motor_time_constant.map(positive_time_constant).transpose()?;
            if let Some(t) = wind_from.filter(|t| !(t.is_finite() && *t >= 0.0)) {
                return Err(format!("--wind-from must be a time >= 0 s, got {t}"));
            }
            let tilt_max_deg = tilt_max_deg.map(tilt_limit).transpose()?;
            check_tilt_limit(ocp == OcpKind::Constrained, tilt_max_deg)?;
            let flight = WindSweepFlight {
                mode: solver.mode(),
                plant: plant.kind(),
                physics,
                estimator_lag,
                wind_from,
                constrained: ocp == OcpKind::Constrained,
                tilt_max_deg,
                stage_steps: stage_steps.map(|s| s.0),
                levenberg_marquardt,
                estimator_gate: effects.estimator_gate,
            };
            wind_sweep_command(&spec, &flight, &fractions, threads, output)
        }
        Command::Bench { json, only, solvers, plants, out, no_plots, force, qp } => {
            let plants: Vec<PlantKind> = if plants.is_empty() {
                vec![PlantKind::Rk4, PlantKind::Physics]
            } else {
                plants.into_iter().map(PlantArg::kind).collect()
            };
            if let Some(file) = &json {
                check_output_file(file)?;
            }
            let output = out.as_deref().map(|dir| (dir, force));
            bench(&spec, &only, &solvers, &plants, qp, json.as_deref(), output, !no_plots)
        }
    }
}

/// `<scenario>-<solver>-<plant>` as one file name: a scenario name from a
/// file may hold anything (`../../x`, `/etc`), so every character but
/// letters, digits, `.`, `_` and `-` becomes `_`, and a leading `.` too.
fn run_dir_name(sc: &Scenario, mode: SolverMode, ocp: OcpKind) -> String {
    let name: String = sc
        .name
        .chars()
        .enumerate()
        .map(|(i, c)| if c.is_ascii_alphanumeric() || c == '_' || c == '-' || (c == '.' && i > 0) { c } else { '_' })
        .collect();
    let variant = match ocp {
        OcpKind::Nominal => "",
        OcpKind::Constrained => "-constrained",
    };
    format!("{name}{variant}-{mode}-{}", sc.plant.name())
}

/// `base` if it does not exist or is empty, else the first free
/// `base-2`, `base-3`, ...
fn fresh_dir(base: &Path) -> PathBuf {
    let free = |p: &Path| std::fs::read_dir(p).map_or(true, |mut entries| entries.next().is_none());
    if free(base) {
        return base.to_path_buf();
    }
    let mut name = base.as_os_str().to_owned();
    name.push("-");
    (2..).map(|i| PathBuf::from(format!("{}{i}", name.to_string_lossy()))).find(|p| free(p)).unwrap_or_default()
}

/// The files a run writes into its folder.
fn is_run_output(path: &Path) -> bool {
    path.is_file() && matches!(path.extension().and_then(|e| e.to_str()), Some("csv" | "json" | "png"))
}

/// Makes `dir` for a run's files. An existing folder must be empty, or with
/// `force` its CSV, JSON and PNG files (an earlier run's) are removed first;
/// anything else in it is left alone and reported.
fn prepare_output_dir(dir: &Path, force: bool) -> Result<(), String> {
    let cannot = |what: &str, e: std::io::Error| format!("cannot {what} {}: {e}", dir.display());
    if dir.exists() {
        if !dir.is_dir() {
            return Err(format!("{} exists and is not a folder", dir.display()));
        }
        let entries: Vec<PathBuf> =
            std::fs::read_dir(dir).map_err(|e| cannot("read", e))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
        if !entries.is_empty() && !force {
            return Err(format!(
                "{} already holds {} entries (an earlier run?); pass --force to replace its files or choose another --out",
                dir.display(),
                entries.len()
            ));
        }
        for path in entries.iter().filter(|p| is_run_output(p)) {
            std::fs::remove_file(path).map_err(|e| format!("cannot remove {}: {e}", path.display()))?;
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| cannot("create", e))
}

/// Checks before a run that `file` can be written: not a folder, in a
/// folder that exists.
fn check_output_file(file: &Path) -> Result<(), String> {
    if file.is_dir() {
        return Err(format!("{} is a folder, not a file", file.display()));
    }
    match file.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(parent) if !parent.is_dir() => Err(format!(
            "cannot write {}: {} is not a folder{}",
            file.display(),
            parent.display(),
            if parent.exists() { "" } else { " (it does not exist)" }
        )),
        _ => Ok(()),
    }
}

/// Writes `text` and a newline to `file` whole or not at all: into a
/// temporary file beside it, then renamed over it.
fn write_text(file: &Path, text: &str) -> Result<(), String> {
    check_output_file(file)?;
    report::write_whole(file, |w| writeln!(w, "{text}")).map_err(|e| format!("cannot write {}: {e}", file.display()))
}

/// How `fly_and_write` runs and what it writes.
#[derive(Clone)]
struct RunOptions {
    qp: QpKind,
    /// Write the PNG plots (with a folder).
    plots: bool,
    /// Say on stderr what was written.
    announce: bool,
    /// Wall-clock budget of each SQP solve (`None`: the scenario's, else none).
    sqp_budget: Option<Duration>,
    /// SQP iteration limit (`None`: the scenario's, else the spec's).
    max_iter: Option<usize>,
    /// Which OCP the controller solves (`None`: the scenario's, else nominal).
    ocp: Option<OcpKind>,
    /// The Hessian of its QPs (`None`: the scenario's, else adaptive).
    hessian: Option<HessianKind>,
    /// The reference governor (`None`: the scenario's, else off).
    governor: Option<bool>,
    /// The disturbance estimator (`None`: the scenario's, else none).
    estimator: Option<EstimatorKind>,
    /// The constrained OCP's tilt limit (deg; `None`: constrained.toml's).
    tilt_max_deg: Option<f64>,
    /// A non-uniform OCP grid (`None`: the scenario's, else the spec's).
    stage_steps: Option<Vec<f64>>,
    /// SQP's line search (`None`: the scenario's, else off).
    line_search: Option<bool>,
    /// Levenberg-Marquardt damping (`None`: the scenario's, else 0).
    levenberg_marquardt: Option<f64>,
    /// The estimator's innovation gate (`None`: the scenario's, else none).
    estimator_gate: Option<f64>,
}

impl RunOptions {
    /// The OCP of `sc`: the command line's, else the scenario file's, else nominal.
    fn ocp_of(&self, sc: &Scenario) -> OcpKind {
        self.ocp
            .or(sc.settings.ocp.map(|v| match v {
                OcpVariant::Nominal => OcpKind::Nominal,
                OcpVariant::Constrained => OcpKind::Constrained,
            }))
            .unwrap_or(OcpKind::Nominal)
    }

    /// The constrained OCP's tilt limit for `sc`: the command line's, else
    /// the scenario file's, else none (constrained.toml's).
    fn tilt_of(&self, sc: &Scenario) -> Option<f64> {
        self.tilt_max_deg.or(sc.settings.tilt_max_deg)
    }
}

/// Flies one scenario (progress bar on stderr), writes the CSV log and the
/// plots into `dir` when given, and returns the summary.
fn fly_and_write(
    spec: &BenchmarkSpec,
    sc: &Scenario,
    mode: SolverMode,
    options: &RunOptions,
    dir: Option<&Path>,
) -> Result<Summary, String> {
    let &RunOptions { qp, plots, announce, sqp_budget, max_iter, ocp: _, hessian, governor, estimator, .. } = options;
    // The command line wins over the scenario file, which wins over the defaults.
    let ocp_kind = options.ocp_of(sc);
    let hessian = hessian.or(sc.settings.hessian.map(HessianKind::of)).unwrap_or(HessianKind::Adaptive);
    let estimator = estimator.or(sc.estimator).unwrap_or_default();
    let base = ClosedLoopConfig::from_spec(spec, mode);
    let config = ClosedLoopConfig {
        sqp_time_limit: sqp_budget.or(sc.settings.sqp_budget),
        sqp_max_iter: max_iter.or(sc.settings.sqp_max_iter).unwrap_or(base.sqp_max_iter),
        sqp_line_search: options.line_search.or(sc.settings.line_search).unwrap_or(false),
        levenberg_marquardt: options.levenberg_marquardt.or(sc.settings.levenberg_marquardt).unwrap_or(0.0),
        governor: governor.or(sc.settings.governor).unwrap_or(false).then(GovernorSettings::default),
        estimator,
        estimator_gate: options.estimator_gate,
        ..base
    };
    let mut config = config;
    if let Some(steps) = options.stage_steps.as_ref().or(sc.settings.stage_steps.as_ref()) {
        config.use_grid(steps);
    }
    if ocp_kind == OcpKind::Constrained {
        config.use_constrained(spec, options.tilt_of(sc))?;
    }
    let ocp = config.build_ocp()?;
    let settings = SqpSettings { hessian: hessian.approximation(), ..config.sqp_settings() };
    let solver = match dir.filter(|_| sc.recorder.cap > 0) {
        None => qp.solver(ocp, settings, true)?,
        Some(dir) => {
            // The recorder writes the engine's settings into its files.
            let mut record = match qp {
                QpKind::Clarabel => kestrel_app::instance::QpRecord::Clarabel,
                QpKind::Riccati => kestrel_app::instance::QpRecord::Riccati((&RiccatiSettings::realtime()).into()),
            };
            if let (true, kestrel_app::instance::QpRecord::Riccati(r)) = (sc.recorder.exact_replay, &mut record) {
                r.warm_start = false;
            }
            let recorder_dir = dir.join("recorder");
            recorder::clear(&recorder_dir).map_err(|e| format!("{}: {e}", sc.name))?;
            config.recorder = Some(recorder::RecorderConfig {
                cap: sc.recorder.cap,
                exact_replay: sc.recorder.exact_replay,
                ..recorder::RecorderConfig::new(recorder_dir, record.clone())
            });
            record.solver(ocp, settings)?
        }
    };
    let stretch = config.governor.map_or(1.0, |g| g.max_stretch);
    let bar = ProgressBar::new((stretch * sc.duration / config.control_period).round() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} steps {elapsed_precise} eta {eta}")
            .map_err(|e| e.to_string())?
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("{} {} {}", sc.name, mode, sc.plant.name()));
    let progress = |i: usize, _: usize| {
        if i % 10 == 0 {
            bar.set_position(i as u64);
        }
    };
    let log = build_scenario_plant(sc, &spec.vehicle, &config)
        .and_then(|mut plant| fly(&config, sc, solver, plant.as_mut(), progress))
        .map_err(|e| format!("{}: {e}", sc.name))?;
    bar.finish_and_clear();
    let summary = Summary::of(&log);
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let csv = dir.join("log.csv");
        report::write_csv_file(&log, &csv).map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
        let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
        write_text(&dir.join("summary.json"), &json)?;
        let mut written = vec![csv];
        if plots {
            written.extend(report::plot::write_all(&log, dir).map_err(|e| format!("plots in {}: {e}", dir.display()))?);
            if summary.faults.is_some() {
                written.push(faults::write_timeline(&log, dir)?);
            }
        }
        if let Some(r) = log.recorder.as_ref().filter(|r| !r.written.is_empty() || r.not_written > 0) {
            eprintln!(
                "kestrel track: {}: the flight recorder wrote {} step files into {} ({} more steps not written: the cap is {}); replay one with `kestrel solve <file>`",
                sc.name,
                r.written.len(),
                r.dir.display(),
                r.not_written,
                sc.recorder.cap
            );
            for e in &r.write_errors {
                eprintln!("kestrel track: warning: {e}");
            }
        }
        if announce {
            eprintln!(
                "kestrel track: {} {} {}: wrote {} files into {}",
                sc.name,
                mode,
                sc.plant.name(),
                written.len() + 1,
                dir.display()
            );
        }
    }
    Ok(summary)
}

fn print_tables(summaries: &[Summary]) {
    if let Some(first) = summaries.first() {
        println!(
            "QP engine: {}; times in ms per control step (wall clock around the solver calls); percentiles interpolate linearly between closest ranks (numpy's default)\n",
            first.qp_engine
        );
    }
    println!("{}", report::markdown_table(summaries));
    let phases = report::rti_phase_table(summaries);
    if !phases.is_empty() {
        println!("{phases}");
    }
    if summaries.iter().any(|s| s.lost && s.governor.is_none()) {
        println!(
            "A run was lost: the vehicle could not keep up with the reference's clock. With `--governor on` the clock slows instead, so that the vehicle follows the whole path as fast as it can.\n"
        );
    }
    let governor = report::governor_table(summaries);
    if !governor.is_empty() {
        println!(
            "Reference governor: the reference's clock slowed where the vehicle could not keep up; the run lasted until it reached the end of the scenario (at most the cap). Path distance: to the nearest point of the whole path.\n\n{governor}"
        );
    }
    let constraints = report::constraint_table(summaries);
    if !constraints.is_empty() {
        println!("Constrained OCP: steps whose plan had each kind of row at its bound (within 1e-6):\n\n{constraints}");
    }
    let runs: Vec<(String, Option<faults::FaultSummary>)> =
        summaries.iter().map(|s| (format!("{} {} {}", s.scenario, s.solver, s.plant), s.faults.clone())).collect();
    let fault_table = faults::markdown_table(&runs);
    if !fault_table.is_empty() {
        println!("Faults (injected measurement faults, solver failures, fallbacks, rotor fault):\n\n{fault_table}");
    }
    let anchor = report::anchor_tables(summaries);
    if !anchor.is_empty() {
        println!("Against the acados anchor (data/benchmark/acados_anchor_rmse.json):\n\n{anchor}");
    }
}

#[allow(clippy::too_many_arguments)] // one per command-line option
fn bench(
    spec: &BenchmarkSpec,
    only: &[String],
    solvers: &[SolverKind],
    plants: &[PlantKind],
    qp: QpKind,
    json: Option<&Path>,
    out: Option<(&Path, bool)>,
    plots: bool,
) -> Result<(), String> {
    let names: Vec<String> =
        if only.is_empty() { scenario::BUILTIN.iter().map(|s| (*s).to_owned()).collect() } else { only.to_vec() };
    let modes: Vec<SolverMode> = if solvers.is_empty() {
        vec![SolverMode::Sqp, SolverMode::Rti]
    } else {
        solvers.iter().map(|s| s.mode()).collect()
    };
    // Every run and its folder first, so that a bad name or folder stops
    // the benchmark before the first flight.
    let mut runs = Vec::new();
    for name in &names {
        let scenarios = Scenario::builtin(spec, name, None).map_err(|e| e.to_string())?;
        for &plant in plants {
            for &mode in &modes {
                for sc in &scenarios {
                    let sc = Scenario { plant, ..sc.clone() };
                    let dir = out.map(|(d, _)| d.join(run_dir_name(&sc, mode, OcpKind::Nominal)));
                    if let (Some(dir), Some((_, force))) = (&dir, out) {
                        prepare_output_dir(dir, force)?;
                    }
                    runs.push((sc, mode, dir));
                }
            }
        }
    }
    let mut summaries = Vec::new();
    for (sc, mode, dir) in &runs {
        let options = RunOptions {
            qp,
            plots,
            announce: false,
            sqp_budget: None,
            max_iter: None,
            ocp: Some(OcpKind::Nominal),
            hessian: Some(HessianKind::Adaptive),
            governor: Some(false),
            estimator: None,
            tilt_max_deg: None,
            stage_steps: None,
            line_search: None,
            levenberg_marquardt: None,
            estimator_gate: None,
        };
        summaries.push(fly_and_write(spec, sc, *mode, &options, dir.as_deref())?);
    }
    print_tables(&summaries);
    if let Some(file) = json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "schema": "kestrel-bench/1",
            "runs": summaries,
        }))
        .map_err(|e| e.to_string())?;
        write_text(file, &text)?;
    }
    Ok(())
}

/// What `kestrel solve` solves with (`None`: the file's, else the default).
struct SolveOptions {
    kind: Option<SolverKind>,
    qp: Option<QpKind>,
    tol: Option<f64>,
    max_iter: Option<usize>,
    ocp: Option<OcpKind>,
    hessian: Option<HessianKind>,
}

fn solve(spec: &BenchmarkSpec, path: &Path, options: SolveOptions, out: Option<&Path>) -> Result<(), String> {
    use kestrel_app::instance::{HessianName, QpRecord, SolveMode, SolveOverrides};
    let SolveOptions { kind, qp, tol, max_iter, ocp, hessian } = options;
    if let Some(file) = out {
        check_output_file(file)?;
    }
    let mut instance = Instance::load(path).map_err(|e| e.to_string())?;
    let at = |e: String| format!("{}: {e}", path.display());
    for warning in kestrel_app::benchmark::check_attitude(&mut instance.x0).map_err(at)? {
        eprintln!("kestrel solve: warning: {}: {warning}", path.display());
    }
    let overrides = SolveOverrides {
        mode: kind.map(|k| match k {
            SolverKind::Sqp => SolveMode::Sqp,
            SolverKind::Rti => SolveMode::Rti,
        }),
        qp: qp.map(|q| match q {
            QpKind::Clarabel => QpRecord::Clarabel,
            QpKind::Riccati => QpRecord::Riccati((&RiccatiSettings::default()).into()),
        }),
        tol,
        max_iter,
        constrained: ocp.map(|o| o == OcpKind::Constrained),
        hessian: hessian.map(|h| match h {
            HessianKind::GaussNewton => HessianName::GaussNewton,
            HessianKind::Exact => HessianName::Exact,
            HessianKind::Adaptive => HessianName::Adaptive,
        }),
    };
    let solved = kestrel_app::instance::solve(spec, &instance, &path.display().to_string(), &overrides)
        .map_err(|e| e.to_string())?;
    let (output, report) = (&solved.output, &solved.report);
    let json = serde_json::to_string_pretty(output).map_err(|e| e.to_string())?;
    match out {
        Some(file) => write_text(file, &json)?,
        // A closed pipe (`kestrel solve f.json | head`) is not a crash.
        None => {
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), "{json}");
        }
    }
    eprintln!(
        "kestrel solve: {} ({} OCP) after {} SQP iterations ({} QP iterations), KKT residual {:.2e}, cost {:.10e}, largest soft violation {:.2e}, {:.2} ms",
        output.status,
        output.ocp,
        output.sqp_iterations,
        output.qp_iterations,
        output.kkt_residual,
        output.cost,
        output.largest_soft_violation,
        output.solve_ms
    );
    if let Some(k) = report.exact_hessian_from.filter(|_| solved.settings.hessian == HessianName::Adaptive) {
        eprintln!("kestrel solve: Gauss-Newton stalled; the exact Hessian took over at SQP iteration {k}");
    }
    if matches!(report.status, SqpStatus::MaxIterations | SqpStatus::TimeLimit) {
        eprintln!(
            "kestrel solve: warning: NOT CONVERGED ({}): the output is the last iterate, KKT residual {:.2e} above the tolerance {:e}; raise --max-iter or try --hessian exact",
            output.status, output.kkt_residual, solved.settings.tol_stat
        );
    }
    Ok(())
}

/// Sensor noise of `kestrel sweep --sensor-noise`: standard deviations of
/// position (m), velocity (m/s), attitude (rad) and rates (rad/s).
const SWEEP_SENSOR_NOISE: [f64; 4] = [1e-3, 1e-2, 1e-3, 1e-2];

/// The physics plant's effects a sweep can switch on.
#[derive(clap::Args, Debug, Clone, Copy)]
struct PlantEffects {
    /// Physics plant only: measurement noise with standard deviations
    /// 1 mm, 1 cm/s, 1 mrad and 10 mrad/s.
    #[arg(long)]
    sensor_noise: bool,
    /// Physics plant only: first-order motor lag with this time constant (s).
    #[arg(long)]
    motor_time_constant: Option<f64>,
    /// The motor lag the estimator assumes (s; give it the motors' time
    /// constant when it is known, e.g. that of --motor-time-constant);
    /// default: the scenario file's `motor_time_constant`, else none.
    #[arg(long)]
    estimator_motor_time_constant: Option<f64>,
    /// The estimator's innovation gate (as `kestrel track --estimator-gate`);
    /// default: the scenario file's `estimator_gate`, else none.
    #[arg(long, value_parser = estimator_gate_arg)]
    estimator_gate: Option<f64>,
}

fn positive_time_constant(tau: f64) -> Result<f64, String> {
    if tau.is_finite() && tau > 0.0 {
        Ok(tau)
    } else {
        Err(format!("--estimator-motor-time-constant must be positive, got {tau}"))
    }
}

impl PlantEffects {
    /// The physics settings with these effects; an error if any is asked
    /// of a plant that has none.
    fn settings(self, plant: PlantKind) -> Result<PhysicsSettings, String> {
        if plant != PlantKind::Physics && (self.sensor_noise || self.motor_time_constant.is_some()) {
            return Err(format!(
                "--sensor-noise and --motor-time-constant need --plant physics (the {} plant has neither)",
                plant.name()
            ));
        }
        Ok(PhysicsSettings {
            sensor_noise: self.sensor_noise.then_some(SWEEP_SENSOR_NOISE),
            motor_time_constant: self.motor_time_constant,
            ..PhysicsSettings::default()
        })
    }
}

/// Where a sweep writes.
#[derive(clap::Args)]
struct Output {
    /// Output folder (default out/<sweep>-<scenario>-<solver>-<plant>/, or
    /// the next free one).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the sweep's summary as JSON here too.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// Replace the files of an earlier sweep in a non-empty --out folder.
    #[arg(long)]
    force: bool,
}

impl Output {
    /// The sweep's folder (made, and checked as for `track`) and its JSON
    /// file's place, before anything is flown.
    fn prepare(&self, default_name: &str) -> Result<PathBuf, String> {
        if let Some(file) = &self.json {
            check_output_file(file)?;
        }
        let dir = match &self.out {
            Some(d) => d.clone(),
            None if self.force => Path::new("out").join(default_name),
            None => fresh_dir(&Path::new("out").join(default_name)),
        };
        prepare_output_dir(&dir, self.force)?;
        Ok(dir)
    }
}

/// What `kestrel sweep` flies, besides the scenario and the ranges.
struct SweepRequest {
    runs: usize,
    seed: u64,
    solver: Option<SolverKind>,
    plant: Option<PlantKind>,
    estimator: Option<EstimatorKind>,
    threads: Option<usize>,
    motor_time_constant: Option<f64>,
    estimator_motor_time_constant: Option<f64>,
    estimator_gate: Option<f64>,
    output: Output,
}

fn sweep_bar(len: usize, prefix: String) -> Result<ProgressBar, String> {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} runs {elapsed_precise} eta {eta}")
            .map_err(|e| e.to_string())?
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix);
    Ok(bar)
}

fn threads_of(threads: Option<usize>) -> Result<usize, String> {
    match threads {
        Some(0) => Err("--threads must be at least 1".into()),
        Some(t) => Ok(t),
        None => Ok(sweep::default_threads()),
    }
}

fn monte_carlo_sweep(
    given: Option<&BenchmarkSpec>,
    scenario_name: &str,
    ranges: &Randomisation,
    request: SweepRequest,
) -> Result<(), String> {
    if request.runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    let threads = threads_of(request.threads)?;
    let (spec, mut scenarios, file_solver) =
        scenario::resolve(given, scenario_name, None).map_err(|e| e.to_string())?;
    let [base] = scenarios.as_mut_slice() else {
        return Err(format!(
            "{scenario_name} is {} runs (one per wind fraction); a sweep draws its own wind: sweep `line` or a scenario file",
            scenarios.len()
        ));
    };
    let mut flight = FlightSettings::new(
        request.solver.map(SolverKind::mode).or(file_solver).unwrap_or(SolverMode::Rti),
        request.plant.unwrap_or(base.plant),
        request.estimator.or(base.estimator).unwrap_or_default(),
    );
    if flight.plant != PlantKind::Physics && (ranges.sensor_noise.is_some() || request.motor_time_constant.is_some()) {
        return Err(format!(
            "--sensor-noise and --motor-time-constant need --plant physics (the {} plant has neither)",
            flight.plant.name()
        ));
    }
    // The file's OCP and [physics] are the base; the command line's lag wins.
    flight.constrained = base.settings.ocp == Some(OcpVariant::Constrained);
    flight.physics = base.physics.clone();
    if request.motor_time_constant.is_some() {
        flight.physics.motor_time_constant = request.motor_time_constant;
    }
    if let Some(tau) = request.estimator_motor_time_constant {
        base.settings.motor_time_constant = Some(positive_time_constant(tau)?);
    }
    if request.estimator_gate.is_some() {
        base.settings.estimator_gate = request.estimator_gate;
    }
    let base = &*base;
    ClosedLoopConfig::from_spec(&spec, flight.mode)
        .control_steps(base.duration)
        .map_err(|e| format!("{}: {e}", base.name))?;
    let label = format!("{} {} {}", base.name, flight.mode, flight.plant.name());
    let dir = request.output.prepare(&format!("sweep-{}", label.replace(' ', "-")))?;
    let bar = sweep_bar(request.runs, label.clone())?;
    let start = std::time::Instant::now();
    let plan = MonteCarloPlan { randomisation: ranges.clone(), runs: request.runs, seed: request.seed };
    let runs = sweep::monte_carlo(&spec, base, &flight, &plan, threads, || bar.inc(1));
    let wall_s = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let header = MonteCarloHeader { scenario: base.name.clone(), flight, plan };
    let summary = MonteCarloSummary::of(&runs, header, wall_s, threads);
    println!("{}", summary.markdown());
    let csv = dir.join("runs.csv");
    report::write_whole(&csv, |w| sweep::write_runs_csv(&runs, w))
        .map_err(|e| format!("cannot write {}: {e}", csv.display()))?;
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    write_text(&dir.join("summary.json"), &json)?;
    let mut written = 2;
    if !request.output.no_plots {
        written += sweep::plot::write_monte_carlo(&runs, &label, &dir)?.len();
    }
    if let Some(file) = &request.output.json {
        write_text(file, &json)?;
    }
    eprintln!("kestrel sweep: {label}: wrote {written} files into {}", dir.display());
    Ok(())
}

/// `--tilt-max-deg D` checked: an angle in (0, 180) degrees.
fn tilt_limit(deg: f64) -> Result<f64, String> {
    kestrel_app::benchmark::TiltLimitError::check(deg).map_err(|e| format!("--tilt-max-deg: {e}"))
}

/// `--estimator-gate`: a threshold as [`scenario::estimator_gate`] checks it.
fn estimator_gate_arg(text: &str) -> Result<f64, String> {
    let threshold: f64 = text.parse().map_err(|e| format!("not a number: {e}"))?;
    scenario::estimator_gate(threshold)
}

/// `--levenberg-marquardt`: a damping as [`scenario::levenberg_marquardt`] checks it.
fn levenberg_marquardt_arg(text: &str) -> Result<f64, String> {
    let lambda: f64 = text.parse().map_err(|e| format!("{e}"))?;
    scenario::levenberg_marquardt(lambda)
}

/// `--stage-steps`: an OCP grid as [`parse_stage_steps`] reads it.
#[derive(Debug, Clone)]
struct StageSteps(Vec<f64>);

fn stage_steps_arg(text: &str) -> Result<StageSteps, String> {
    parse_stage_steps(text).map(StageSteps)
}

/// A grid as runs of equal intervals: `2 x 10 ms, 20 x 50 ms`.
fn grid_label(steps: &[f64]) -> String {
    let mut runs: Vec<(usize, f64)> = Vec::new();
    for &h in steps {
        match runs.last_mut() {
            Some((count, last)) if *last == h => *count += 1,
            _ => runs.push((1, h)),
        }
    }
    runs.iter().map(|(count, h)| format!("{count} x {} ms", h * 1e3)).collect::<Vec<_>>().join(", ")
}

/// How `kestrel wind-sweep` flies each wind.
struct WindSweepFlight {
    mode: SolverMode,
    plant: PlantKind,
    physics: PhysicsSettings,
    /// The motor lag the estimator assumes (s).
    estimator_lag: Option<f64>,
    /// When the wind starts (s; none: at 0).
    wind_from: Option<f64>,
    /// Fly the constrained OCP.
    constrained: bool,
    /// Its tilt limit (deg; none: constrained.toml's).
    tilt_max_deg: Option<f64>,
    /// A non-uniform OCP grid (none: the spec's).
    stage_steps: Option<Vec<f64>>,
    /// Levenberg-Marquardt damping (none: off).
    levenberg_marquardt: Option<f64>,
    /// The estimator's innovation gate (none: off).
    estimator_gate: Option<f64>,
}

impl WindSweepFlight {
    /// The sweep's flight settings (the estimator is set per run).
    fn settings(&self) -> FlightSettings {
        FlightSettings {
            physics: self.physics.clone(),
            constrained: self.constrained,
            tilt_max_deg: self.tilt_max_deg,
            ..FlightSettings::new(self.mode, self.plant, EstimatorKind::None)
        }
    }
}

fn wind_sweep_command(
    spec: &BenchmarkSpec,
    flight: &WindSweepFlight,
    fractions: &[f64],
    threads: Option<usize>,
    output: Output,
) -> Result<(), String> {
    let threads = threads_of(threads)?;
    let wind = spec.wind().ok_or("the spec has no line_with_wind trajectory to sweep")?;
    let fractions = if fractions.is_empty() { wind.sweep() } else { fractions.to_vec() };
    let mut winds = Vec::with_capacity(fractions.len());
    for f in fractions {
        winds.extend(Scenario::builtin(spec, "wind", Some(f)).map_err(|e| e.to_string())?);
    }
    for w in &mut winds {
        w.settings.motor_time_constant = flight.estimator_lag;
        w.settings.stage_steps.clone_from(&flight.stage_steps);
        w.settings.levenberg_marquardt = flight.levenberg_marquardt;
        w.settings.estimator_gate = flight.estimator_gate;
        if let (Some(start), Disturbance::Constant(force)) = (flight.wind_from, &w.disturbance) {
            w.disturbance = Disturbance::From { force: *force, start };
        }
    }
    let (mode, plant) = (flight.mode, flight.plant);
    let ocp = if flight.constrained { "-constrained" } else { "" };
    let tilt = flight.tilt_max_deg.map_or_else(String::new, |d| format!(", tilt limit {d} deg"));
    let grid = flight
        .stage_steps
        .as_ref()
        .map_or_else(String::new, |s| format!(", {} OCP stages of {}", s.len(), grid_label(s)));
    let damping = flight.levenberg_marquardt.map_or_else(String::new, |l| format!(", Levenberg-Marquardt {l}"));
    let gate = flight.estimator_gate.map_or_else(String::new, |g| format!(", estimator gate {g}"));
    let label = format!(
        "{mode} {}{}{tilt}{grid}{damping}{gate}",
        plant.name(),
        if flight.constrained { " constrained OCP" } else { "" }
    );
    let on_grid = if flight.stage_steps.is_some() { "-grid" } else { "" };
    let dir = output.prepare(&format!("wind-sweep{ocp}{on_grid}-{mode}-{}", plant.name()))?;
    let bar = sweep_bar(2 * winds.len(), format!("wind sweep {label}"))?;
    let points = sweep::wind_sweep(spec, &winds, &flight.settings(), threads, || bar.inc(1));
    bar.finish_and_clear();
    let table = sweep::wind_table(&points);
    println!("Constant wind along x on the line, {label}; lost = error above the loss threshold or flipped\n\n{table}");
    let json = serde_json::to_string_pretty(&points).map_err(|e| e.to_string())?;
    write_text(&dir.join("wind_sweep.json"), &json)?;
    write_text(&dir.join("wind_sweep.md"), &table)?;
    let mut written = 2;
    if !output.no_plots {
        sweep::plot::write_wind_sweep(&points, &label, &dir)?;
        written += 1;
    }
    if let Some(file) = &output.json {
        write_text(file, &json)?;
    }
    eprintln!("kestrel wind-sweep: {label}: wrote {written} files into {}", dir.display());
    Ok(())
}
