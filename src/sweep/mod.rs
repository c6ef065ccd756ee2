//! Many closed loops at once: the Monte Carlo sweep over randomised
//! conditions (`kestrel sweep`) and the constant-wind sweep on the line
//! (`kestrel wind-sweep`).
//!
//! Runs are independent, so they are flown on worker threads (one solver,
//! plant and kernels per run, made on the thread that flies it) and
//! collected in run order: the outcome of a sweep depends on its seed only,
//! not on the number of threads or their timing (solve times aside).
//!
//! A Monte Carlo run draws, from `(seed, run index)` alone:
//! - a constant wind of a uniform magnitude in `[0, wind_max]` (m g) from a
//!   uniform horizontal direction, on the plant only;
//! - the plant's mass and each principal inertia scaled by a uniform factor
//!   in `[1 − e, 1 + e]`, unknown to the controller (the rotors keep their
//!   absolute thrust limit);
//! - an initial position offset, uniform in a horizontal disc of radius
//!   `initial_offset`, plus up to `initial_offset` upwards (the physics plant
//!   cannot start below the ground);
//! - with the physics plant, optional sensor noise with its own seed (the
//!   physics plant's sensor noise applies only to the physics plant).

pub mod plot;

use std::sync::atomic::{AtomicUsize, Ordering};

use kestrel::nalgebra::Vector3;
use kestrel::qp::riccati::RiccatiSettings;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::models::quadrotor;
use crate::report::{Summary, percentile};
use crate::sim::closed_loop::{ClosedLoopConfig, SolverMode, check_tilt_limit, fly};
use crate::sim::estimator::EstimatorKind;
use crate::sim::physics::{PhysicsPlant, PhysicsSettings};
use crate::sim::plant::{Disturbance, Plant, Rk4Plant};
use crate::sim::scenario::{PlantKind, Scenario};
use crate::spec::BenchmarkSpec;

/// The ranges a Monte Carlo run draws from (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Randomisation {
    /// Largest wind force (m g).
    pub wind_max: f64,
    /// Relative mass error `e` (the factor is uniform in `[1 − e, 1 + e]`).
    pub mass_error: f64,
    /// Relative error of each principal inertia.
    pub inertia_error: f64,
    /// Radius of the initial position offset (m).
    pub initial_offset: f64,
    /// Sensor noise of the physics plant, standard deviations of
    /// `[position (m), velocity (m/s), attitude (rad), rates (rad/s)]`.
    pub sensor_noise: Option<[f64; 4]>,
}

impl Default for Randomisation {
    fn default() -> Self {
        Self { wind_max: 0.5, mass_error: 0.2, inertia_error: 0.3, initial_offset: 0.1, sensor_noise: None }
    }
}

impl Randomisation {
    /// Checks that every range is finite and non-negative, and that the
    /// errors keep mass and inertia positive.
    ///
    /// # Errors
    /// A message naming the bad range.
    pub fn validate(&self) -> Result<(), String> {
        let check = |name: &str, v: f64, max: f64| {
            if v.is_finite() && (0.0..=max).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} must be in [0, {max}], got {v}"))
            }
        };
        check("wind_max (m g)", self.wind_max, 2.0)?;
        check("mass_error", self.mass_error, 0.9)?;
        check("inertia_error", self.inertia_error, 0.9)?;
        check("initial_offset (m)", self.initial_offset, 5.0)?;
        if let Some(sigma) = self.sensor_noise {
            if !sigma.iter().all(|s| s.is_finite() && *s >= 0.0) {
                return Err(format!("sensor noise must be finite and >= 0, got {sigma:?}"));
            }
        }
        Ok(())
    }
}

/// What one Monte Carlo run drew.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Draw {
    /// Run index.
    pub index: usize,
    /// Wind magnitude (m g).
    pub wind_fraction: f64,
    /// Wind direction, degrees from world x towards y.
    pub wind_azimuth_deg: f64,
    /// Plant mass / nominal mass.
    pub mass_factor: f64,
    /// Plant inertias / nominal inertias (x, y, z).
    pub inertia_factors: [f64; 3],
    /// Initial position minus the reference's start (m).
    pub initial_offset_m: [f64; 3],
    /// Seed of the physics plant's sensor noise.
    pub noise_seed: u64,
}

impl Draw {
    /// Run `index` of the sweep seeded `seed`: a function of both alone.
    #[must_use]
    pub fn new(seed: u64, index: usize, ranges: &Randomisation) -> Self {
        // One generator per run, seeded from (seed, index): a run's draw does
        // not depend on how many runs come before it or on which thread.
        let mut rng = StdRng::seed_from_u64(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut factor = |e: f64| 1.0 + e * rng.random_range(-1.0..=1.0);
        let mass_factor = factor(ranges.mass_error);
        let inertia_factors =
            [factor(ranges.inertia_error), factor(ranges.inertia_error), factor(ranges.inertia_error)];
        let wind_fraction = ranges.wind_max * rng.random::<f64>();
        let wind_azimuth_deg = 360.0 * rng.random::<f64>();
        // Uniform in the disc: radius ~ sqrt(uniform).
        let (radius, angle) =
            (ranges.initial_offset * rng.random::<f64>().sqrt(), std::f64::consts::TAU * rng.random::<f64>());
        let up = ranges.initial_offset * rng.random::<f64>();
        Self {
            index,
            wind_fraction,
            wind_azimuth_deg,
            mass_factor,
            inertia_factors,
            initial_offset_m: [radius * angle.cos(), radius * angle.sin(), up],
            noise_seed: rng.random::<u64>() | 1,
        }
    }

    /// The wind force on a vehicle of nominal weight `weight` (N).
    #[must_use]
    pub fn wind_force(&self, weight: f64) -> Vector3<f64> {
        let a = self.wind_azimuth_deg.to_radians();
        self.wind_fraction * weight * Vector3::new(a.cos(), a.sin(), 0.0)
    }
}

/// How the runs of a sweep are flown.
#[derive(Debug, Clone)]
pub struct FlightSettings {
    /// SQP or RTI.
    pub mode: SolverMode,
    /// The plant.
    pub plant: PlantKind,
    /// The disturbance estimator.
    pub estimator: EstimatorKind,
    /// The physics plant's effects (motor lag, sensor noise; its noise seed
    /// is a draw's when there is one).
    pub physics: PhysicsSettings,
    /// Fly the constrained OCP (exact rotor limits) instead of the nominal
    /// one.
    pub constrained: bool,
    /// The constrained OCP's tilt limit (degrees) instead of
    /// `constrained.toml`'s 60; only with `constrained`.
    pub tilt_max_deg: Option<f64>,
}

impl FlightSettings {
    /// `mode` on `plant` with `estimator` and an ideal physics plant.
    #[must_use]
    pub fn new(mode: SolverMode, plant: PlantKind, estimator: EstimatorKind) -> Self {
        Self { mode, plant, estimator, physics: PhysicsSettings::default(), constrained: false, tilt_max_deg: None }
    }
}

/// Flies `scenario` once with `draw` applied (no draw: as it is) and
/// returns its summary.
///
/// # Errors
/// A message if the OCP, the solver or the plant cannot be made, or the
/// closed loop fails to start.
pub fn fly_one(
    spec: &BenchmarkSpec,
    scenario: &Scenario,
    flight: &FlightSettings,
    draw: Option<&Draw>,
) -> Result<Summary, String> {
    let mut config = ClosedLoopConfig { estimator: flight.estimator, ..ClosedLoopConfig::from_spec(spec, flight.mode) };
    // The flight's tilt limit (a command line's) wins over the scenario's.
    let tilt_max_deg = flight.tilt_max_deg.or(scenario.settings.tilt_max_deg);
    check_tilt_limit(flight.constrained, tilt_max_deg)?;
    if let Some(steps) = &scenario.settings.stage_steps {
        config.use_grid(steps);
    }
    // The scenario's SQP settings, as `track` flies them.
    let settings = &scenario.settings;
    config.sqp_line_search = settings.line_search.unwrap_or(false);
    config.sqp_max_iter = settings.sqp_max_iter.unwrap_or(config.sqp_max_iter);
    config.sqp_time_limit = settings.sqp_budget;
    config.levenberg_marquardt = settings.levenberg_marquardt.unwrap_or(0.0);
    if flight.constrained {
        config.use_constrained(spec, tilt_max_deg)?;
    }
    let ocp = config.build_ocp()?;
    let solver = quadrotor::Solver::with_riccati_settings(ocp, config.sqp_settings(), RiccatiSettings::realtime())
        .map_err(|e| e.to_string())?;
    let mut scenario = scenario.clone();
    scenario.plant = flight.plant;
    let mut start = scenario.trajectory.start();
    if let Some(d) = draw {
        start += Vector3::from(d.initial_offset_m);
        let wind = d.wind_force(spec.vehicle.hover_thrust());
        scenario.disturbance = match scenario.disturbance {
            Disturbance::None => Disturbance::Constant(wind),
            Disturbance::Constant(f) => Disturbance::Constant(f + wind),
            other => other,
        };
    }
    let mut plant: Box<dyn Plant> = match flight.plant {
        PlantKind::Rk4 => {
            let mut params = config.ocp.params;
            if let Some(d) = draw {
                params[quadrotor::param::MASS] *= d.mass_factor;
                for (j, i) in
                    [quadrotor::param::IXX, quadrotor::param::IYY, quadrotor::param::IZZ].into_iter().enumerate()
                {
                    params[i] *= d.inertia_factors[j];
                }
            }
            Box::new(Rk4Plant::at_rest(&params, config.plant_step, &start).map_err(|e| e.to_string())?)
        }
        PlantKind::Physics => {
            let mut vehicle = spec.vehicle.clone();
            let mut settings = flight.physics.clone();
            if let Some(d) = draw {
                // Same rotors, different body: the absolute thrust limit stays.
                vehicle.thrust_to_weight /= d.mass_factor;
                vehicle.mass *= d.mass_factor;
                for (j, inertia) in vehicle.inertia.iter_mut().enumerate() {
                    *inertia *= d.inertia_factors[j];
                }
                settings.noise_seed = d.noise_seed;
            }
            Box::new(PhysicsPlant::at_rest(&vehicle, config.plant_step, &start, settings).map_err(|e| e.to_string())?)
        }
    };
    let log = fly(&config, &scenario, solver, plant.as_mut(), |_, _| {}).map_err(|e| e.to_string())?;
    Ok(Summary::of(&log))
}

/// `f(0..n)` on `threads` worker threads, in index order; `done()` is called
/// after each job.
pub fn parallel_map<T: Send>(
    n: usize,
    threads: usize,
    f: impl Fn(usize) -> T + Sync,
    done: impl Fn() + Sync,
) -> Vec<T> {
    let next = AtomicUsize::new(0);
    let threads = threads.clamp(1, n.max(1));
    let mut results: Vec<(usize, T)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= n {
                            break mine;
                        }
                        mine.push((i, f(i)));
                        done();
                    }
                })
            })
            .collect();
        // A worker only panics if `f` does; pass that on as it is.
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect()
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, t)| t).collect()
}

/// The default number of worker threads: the cores this process may use.
#[must_use]
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

/// One Monte Carlo run: what it drew and how it flew.
#[derive(Debug, Clone, Serialize)]
pub struct MonteCarloRun {
    /// The draw.
    pub draw: Draw,
    /// The run's summary, or why it could not be flown.
    pub outcome: Result<Summary, String>,
}

impl MonteCarloRun {
    /// Flown to the end, never lost, never flipped.
    #[must_use]
    pub fn succeeded(&self) -> bool {
        self.outcome.as_ref().is_ok_and(|s| !s.lost && !s.flipped && !s.diverged)
    }
}

/// What a Monte Carlo sweep draws: how many runs, from which ranges, with
/// which seed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MonteCarloPlan {
    /// The ranges drawn from.
    pub randomisation: Randomisation,
    /// Number of runs.
    pub runs: usize,
    /// Seed of every draw.
    pub seed: u64,
}

/// Flies the plan's randomised copies of `scenario` (see the module docs)
/// on `threads` threads; `done()` is called after each run.
#[must_use]
pub fn monte_carlo(
    spec: &BenchmarkSpec,
    scenario: &Scenario,
    flight: &FlightSettings,
    plan: &MonteCarloPlan,
    threads: usize,
    done: impl Fn() + Sync,
) -> Vec<MonteCarloRun> {
    let ranges = &plan.randomisation;
    let mut flight = flight.clone();
    if ranges.sensor_noise.is_some() {
        flight.physics.sensor_noise = ranges.sensor_noise;
    }
    parallel_map(
        plan.runs,
        threads,
        |i| {
            let draw = Draw::new(plan.seed, i, ranges);
            let outcome = fly_one(spec, scenario, &flight, Some(&draw));
            MonteCarloRun { draw, outcome }
        },
        done,
    )
}

/// Writes one CSV row per run: what it drew and how it flew.
///
/// # Errors
/// An I/O error of `w`.
pub fn write_runs_csv(runs: &[MonteCarloRun], w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let mut csv = csv::Writer::from_writer(w);
    csv.write_record([
        "run",
        "wind_mg",
        "wind_azimuth_deg",
        "mass_factor",
        "ixx_factor",
        "iyy_factor",
        "izz_factor",
        "offset_x_m",
        "offset_y_m",
        "offset_z_m",
        "succeeded",
        "rmse_m",
        "max_error_m",
        "final_error_m",
        "lost",
        "flipped",
        "solve_p50_ms",
        "solve_p99_ms",
        "error",
    ])?;
    for r in runs {
        let d = &r.draw;
        let mut row = vec![d.index.to_string(), d.wind_fraction.to_string(), d.wind_azimuth_deg.to_string()];
        row.push(d.mass_factor.to_string());
        row.extend(d.inertia_factors.iter().chain(&d.initial_offset_m).map(f64::to_string));
        row.push(r.succeeded().to_string());
        match &r.outcome {
            Ok(s) => {
                row.extend([s.rmse_norm_m, s.max_error_m, s.final_error_m].map(|v| v.to_string()));
                row.extend([s.lost.to_string(), s.flipped.to_string()]);
                row.extend([s.solve_ms.p50, s.solve_ms.p99].map(|v| v.to_string()));
                row.push(String::new());
            }
            Err(e) => {
                row.extend(std::iter::repeat_n(String::new(), 7));
                row.push(e.clone());
            }
        }
        csv.write_record(&row)?;
    }
    csv.flush()
}

/// Percentiles of one quantity over the runs that were flown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// 5th percentile.
    pub p5: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// Of `values` (all NaN when empty).
    #[must_use]
    pub fn of(values: &[f64]) -> Self {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        if sorted.is_empty() {
            return Self { p5: f64::NAN, p50: f64::NAN, p95: f64::NAN, max: f64::NAN };
        }
        Self {
            p5: percentile(&sorted, 5.0),
            p50: percentile(&sorted, 50.0),
            p95: percentile(&sorted, 95.0),
            max: sorted[sorted.len() - 1],
        }
    }
}

/// What a Monte Carlo sweep found.
#[derive(Debug, Clone, Serialize)]
pub struct MonteCarloSummary {
    /// Scenario flown.
    pub scenario: String,
    /// `sqp` or `rti`.
    pub solver: SolverMode,
    /// Plant.
    pub plant: PlantKind,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Whether the runs flew the constrained OCP (else the nominal one).
    pub constrained: bool,
    /// Seed.
    pub seed: u64,
    /// The ranges drawn from.
    pub randomisation: Randomisation,
    /// Runs flown (or attempted).
    pub runs: usize,
    /// Runs that could not be flown at all.
    pub errors: usize,
    /// Share of runs flown to the end, never lost and never flipped.
    pub success_rate: f64,
    /// RMSE of `|r − r_des|` (m).
    pub rmse_m: Spread,
    /// Largest `|r − r_des|` (m).
    pub max_error_m: Spread,
    /// Final `|r − r_des|` (m).
    pub final_error_m: Spread,
    /// Per-run median solve time (ms).
    pub solve_p50_ms: Spread,
    /// Per-run 99th-percentile solve time (ms).
    pub solve_p99_ms: Spread,
    /// Wall time of the whole sweep (s) and the threads it used.
    pub wall_s: f64,
    /// Worker threads.
    pub threads: usize,
}

impl MonteCarloSummary {
    /// Summarises `runs`.
    #[must_use]
    pub fn of(runs: &[MonteCarloRun], header: MonteCarloHeader, wall_s: f64, threads: usize) -> Self {
        let flown: Vec<&Summary> = runs.iter().filter_map(|r| r.outcome.as_ref().ok()).collect();
        let pick = |f: fn(&Summary) -> f64| Spread::of(&flown.iter().map(|s| f(s)).collect::<Vec<_>>());
        let successes = runs.iter().filter(|r| r.succeeded()).count();
        Self {
            scenario: header.scenario,
            solver: header.flight.mode,
            plant: header.flight.plant,
            estimator: header.flight.estimator,
            constrained: header.flight.constrained,
            seed: header.plan.seed,
            randomisation: header.plan.randomisation,
            runs: runs.len(),
            errors: runs.len() - flown.len(),
            success_rate: if runs.is_empty() { f64::NAN } else { successes as f64 / runs.len() as f64 },
            rmse_m: pick(|s| s.rmse_norm_m),
            max_error_m: pick(|s| s.max_error_m),
            final_error_m: pick(|s| s.final_error_m),
            solve_p50_ms: pick(|s| s.solve_ms.p50),
            solve_p99_ms: pick(|s| s.solve_ms.p99),
            wall_s,
            threads,
        }
    }

    /// The Markdown table of the sweep.
    #[must_use]
    pub fn markdown(&self) -> String {
        let row = |name: &str, s: &Spread, scale: f64, digits: usize| {
            format!(
                "| {name} | {:.digits$} | {:.digits$} | {:.digits$} | {:.digits$} |\n",
                s.p5 * scale,
                s.p50 * scale,
                s.p95 * scale,
                s.max * scale
            )
        };
        let mut out = format!(
            "Monte Carlo: {} runs of {} ({} solver, {} plant, {} OCP, estimator {}), seed {}, {} threads, {:.1} s wall\n\
             Success (flown to the end, never lost or flipped): {:.1} %{}\n\n\
             | quantity | p5 | p50 | p95 | max |\n|---|---:|---:|---:|---:|\n",
            self.runs,
            self.scenario,
            self.solver,
            self.plant.name(),
            if self.constrained { "constrained" } else { "nominal" },
            self.estimator.name(),
            self.seed,
            self.threads,
            self.wall_s,
            100.0 * self.success_rate,
            if self.errors > 0 { format!("; {} runs could not be flown", self.errors) } else { String::new() }
        );
        out += &row("position error RMSE (mm)", &self.rmse_m, 1e3, 2);
        out += &row("largest position error (mm)", &self.max_error_m, 1e3, 2);
        out += &row("final position error (mm)", &self.final_error_m, 1e3, 2);
        out += &row("solve ms p50 per run", &self.solve_p50_ms, 1.0, 3);
        out += &row("solve ms p99 per run", &self.solve_p99_ms, 1.0, 3);
        out
    }
}

/// What identifies a Monte Carlo sweep.
#[derive(Debug, Clone)]
pub struct MonteCarloHeader {
    /// Scenario name.
    pub scenario: String,
    /// How it was flown.
    pub flight: FlightSettings,
    /// What it drew.
    pub plan: MonteCarloPlan,
}

/// One point of the wind sweep: the line flown with a constant wind, with
/// and without the estimator.
#[derive(Debug, Clone, Serialize)]
pub struct WindPoint {
    /// Wind force (m g).
    pub fraction: f64,
    /// Without the estimator.
    pub nominal: Result<Summary, String>,
    /// With the EKF.
    pub estimated: Result<Summary, String>,
    /// The acados anchor's nominal max and final error (m), where recorded.
    pub acados: Option<(f64, f64)>,
}

/// Flies the wind scenarios `winds` (one per fraction, as
/// [`Scenario::builtin`] makes them) as `flight` says, each with and
/// without the estimator (`flight.estimator` is not used).
#[must_use]
pub fn wind_sweep(
    spec: &BenchmarkSpec,
    winds: &[Scenario],
    flight: &FlightSettings,
    threads: usize,
    done: impl Fn() + Sync,
) -> Vec<WindPoint> {
    let mode = flight.mode;
    let estimators = [EstimatorKind::None, EstimatorKind::Ekf];
    let mut flown = parallel_map(
        winds.len() * 2,
        threads,
        |j| {
            let flight = FlightSettings { estimator: estimators[j % 2], ..flight.clone() };
            fly_one(spec, &winds[j / 2], &flight, None)
        },
        done,
    )
    .into_iter();
    winds
        .iter()
        .map(|w| {
            let fraction = w.wind_fraction.unwrap_or(0.0);
            let nominal = flown.next().unwrap_or_else(|| Err("not flown".into()));
            let estimated = flown.next().unwrap_or_else(|| Err("not flown".into()));
            WindPoint { fraction, nominal, estimated, acados: acados_wind_anchor(mode, fraction) }
        })
        .collect()
}

/// The acados anchor's nominal max and final error (m) at `fraction`, where
/// the anchor recorded that fraction.
#[must_use]
pub fn acados_wind_anchor(mode: SolverMode, fraction: f64) -> Option<(f64, f64)> {
    let anchor: serde_json::Value = serde_json::from_str(crate::report::ANCHOR_JSON).ok()?;
    let entry = &anchor["wind"][crate::report::anchor_mode(mode)][format!("{fraction}").as_str()];
    Some((entry["max_err_m"].as_f64()?, entry["final_err_m"].as_f64()?))
}

/// The Markdown table of a wind sweep.
#[must_use]
pub fn wind_table(points: &[WindPoint]) -> String {
    let cell = |s: &Result<Summary, String>| match s {
        Ok(s) => format!(
            "{:.4} | {:.4} | {}",
            s.max_error_m,
            s.final_error_m,
            if s.lost || s.flipped { "yes" } else { "no" }
        ),
        Err(e) => format!("- | - | not flown: {e}"),
    };
    let mut out = String::from(
        "| wind (m g) | max e, no estimator (m) | final e, no estimator (m) | lost | max e, EKF (m) | final e, EKF (m) | lost | acados max / final e (m) |\n\
         |---:|---:|---:|---|---:|---:|---|---|\n",
    );
    for p in points {
        let acados = p.acados.map_or_else(|| "-".to_owned(), |(m, f)| format!("{m:.3} / {f:.3}"));
        out += &format!("| {:.2} | {} | {} | {acados} |\n", p.fraction, cell(&p.nominal), cell(&p.estimated));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_draw_depends_on_seed_and_index_only() {
        let r = Randomisation::default();
        assert_eq!(Draw::new(7, 3, &r), Draw::new(7, 3, &r));
        assert_ne!(Draw::new(7, 3, &r), Draw::new(7, 4, &r));
        assert_ne!(Draw::new(7, 3, &r), Draw::new(8, 3, &r));
    }

    #[test]
    fn draws_stay_in_their_ranges() {
        let r = Randomisation {
            wind_max: 0.4,
            mass_error: 0.1,
            inertia_error: 0.3,
            initial_offset: 0.2,
            sensor_noise: None,
        };
        for i in 0..500 {
            let d = Draw::new(11, i, &r);
            assert!((0.0..=0.4).contains(&d.wind_fraction));
            assert!((0.9..=1.1).contains(&d.mass_factor));
            assert!(d.inertia_factors.iter().all(|f| (0.7..=1.3).contains(f)));
            let [x, y, z] = d.initial_offset_m;
            assert!(x.hypot(y) <= 0.2 + 1e-15 && (0.0..=0.2).contains(&z));
            assert!((d.wind_force(1.0).norm() - d.wind_fraction).abs() < 1e-15);
        }
    }

    #[test]
    fn parallel_map_keeps_the_order_whatever_the_threads() {
        let count = AtomicUsize::new(0);
        let squares = parallel_map(
            50,
            3,
            |i| i * i,
            || {
                count.fetch_add(1, Ordering::Relaxed);
            },
        );
        assert_eq!(squares, (0..50).map(|i| i * i).collect::<Vec<_>>());
        assert_eq!(count.load(Ordering::Relaxed), 50);
        assert!(parallel_map(0, 2, |i| i, || {}).is_empty());
    }

    #[test]
    fn bad_ranges_are_named() {
        let bad = Randomisation { mass_error: 1.5, ..Randomisation::default() };
        assert!(bad.validate().unwrap_err().contains("mass_error"));
        let bad = Randomisation { wind_max: f64::NAN, ..Randomisation::default() };
        assert!(bad.validate().unwrap_err().contains("wind_max"));
        assert!(Randomisation::default().validate().is_ok());
    }

    #[test]
    fn spread_of_nothing_is_nan_and_of_values_is_ordered() {
        assert!(Spread::of(&[]).p50.is_nan());
        let s = Spread::of(&[3.0, 1.0, 2.0, 4.0]);
        assert!(s.p5 <= s.p50 && s.p50 <= s.p95 && s.p95 <= s.max);
        assert_eq!(s.max, 4.0);
    }
}
