//! Reports of closed-loop runs: summary statistics (and their JSON), the
//! CSV log, Markdown tables and PNG plots ([`plot`]).

pub mod plot;

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::models::quadrotor;
use crate::sim::closed_loop::{RunLog, Sample, SolverMode, StepRecord, StepStatus};
use crate::sim::plant::tilt_cosine;

/// Statistics of a series (times in ms per control step).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Smallest value.
    pub min: f64,
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Median (linear interpolation, as numpy's default).
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
    /// Number of values.
    pub n: usize,
}

impl Stats {
    /// Statistics of `values` (all zero for an empty series).
    #[must_use]
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        Self {
            min: sorted[0],
            mean,
            std: var.sqrt(),
            p50: percentile(&sorted, 50.0),
            p99: percentile(&sorted, 99.0),
            max: sorted[n - 1],
            n,
        }
    }
}

/// Percentile `p` (0..=100) of sorted values, linear interpolation between
/// closest ranks (numpy's default method).
#[must_use]
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = p / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Mean and maximum of an iteration count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct IterStats {
    /// Mean per control step.
    pub mean: f64,
    /// Largest in one control step.
    pub max: usize,
}

impl IterStats {
    fn of(values: impl Iterator<Item = usize>) -> Self {
        let (mut sum, mut n, mut max) = (0usize, 0usize, 0usize);
        for v in values {
            sum += v;
            n += 1;
            max = max.max(v);
        }
        Self { mean: if n == 0 { 0.0 } else { sum as f64 / n as f64 }, max }
    }
}

/// Steps with inputs on a bound.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Saturation {
    /// Steps with any input on a bound.
    pub any: usize,
    /// Steps with `fz`, `tx`, `ty`, `tz` on a bound.
    pub per_input: [usize; quadrotor::NU],
    /// `any` as a fraction of the steps.
    pub fraction_any: f64,
    /// Steps with a rotor thrust (inverse mixer) outside `[0, F_max]` by more
    /// than 1e-9 N: the input box is a relaxation of the rotor limits.
    pub rotor_out_of_range: usize,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    /// Flown to the end of the scenario.
    Completed,
    /// Stopped early: the error exceeded the divergence threshold or the
    /// state stopped being finite.
    Diverged,
}

/// The run summary written by `--json`: tracking error, solve times,
/// iterations, saturation, and whether the run was lost, flipped or diverged.
///
/// Every number is finite, and an optional one is absent rather than
/// `null`: `status` says whether the run was flown to its end.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Whether the run was flown to its end or stopped as diverged.
    pub status: RunStatus,
    /// Samples left out of the error statistics because their state was not
    /// finite (only the last one of a diverged run can be).
    pub non_finite_samples: usize,
    /// Scenario name.
    pub scenario: String,
    /// `sqp` or `rti`.
    pub solver: SolverMode,
    /// Plant name.
    pub plant: String,
    /// QP engine.
    pub qp_engine: String,
    /// Control steps flown.
    pub steps: usize,
    /// Simulated time (s).
    pub duration_s: f64,
    /// Wind force in `m g` (wind runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wind_fraction: Option<f64>,
    /// Per-axis position RMSE over the control instants, `t = 0` included (m).
    pub rmse_m: [f64; 3],
    /// RMSE of `|r - r_des|` (m).
    pub rmse_norm_m: f64,
    /// Largest `|r - r_des|` (m).
    pub max_error_m: f64,
    /// `|r - r_des|` at the end (m).
    pub final_error_m: f64,
    /// Controller time per step (ms): RTI prepare + feedback, or SQP solve.
    pub solve_ms: Stats,
    /// RTI preparation (ms); absent for SQP.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prepare_ms: Option<Stats>,
    /// RTI feedback (ms); absent for SQP.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback_ms: Option<Stats>,
    /// SQP iterations per step.
    pub sqp_iterations: IterStats,
    /// QP iterations per step (summed over its SQP iterations).
    pub qp_iterations: IterStats,
    /// Factorisations per RTI feedback (0 = the hot start did it without
    /// one); absent for SQP.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback_factorizations: Option<IterStats>,
    /// SQP steps that stopped at the iteration limit.
    pub max_iteration_steps: usize,
    /// Steps whose SQP spent its time budget.
    pub time_limit_steps: usize,
    /// Steps that failed: a solver error or a rejected measurement.
    pub failed_steps: usize,
    /// Input saturation.
    pub saturation: Saturation,
    /// The error exceeded the loss threshold.
    pub lost: bool,
    /// When it first did (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t_lost_s: Option<f64>,
    /// The loss threshold (m).
    pub loss_threshold_m: f64,
    /// Body z axis pointed down at some instant.
    pub flipped: bool,
    /// The run was stopped (error above 20 m or a non-finite state).
    pub diverged: bool,
    /// Largest tilt of the body z axis from the vertical (deg).
    pub max_tilt_deg: f64,
    /// Largest body rate component (rad/s).
    pub max_rate_rad_s: f64,
    /// Lowest altitude reached (m).
    pub min_altitude_m: f64,
    /// The reference was tracked: not lost and not flipped.
    pub trackable: bool,
    /// The constrained variant's rows over the run, when it flew it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<crate::sim::closed_loop::ConstraintActivity>,
    /// Injected faults, fallbacks and the rotor fault's outcome, when the
    /// run had any ([`crate::sim::faults`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub faults: Option<crate::sim::faults::FaultSummary>,
    /// What the flight recorder wrote, when it was on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorder: Option<crate::sim::recorder::RecorderStats>,
    /// Distance to the nearest point of the whole path curve, whatever the
    /// time (m): how far the vehicle was off the path rather than behind
    /// the clock.
    pub path_distance_m: PathDistance,
    /// What the reference governor did, when the run had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub governor: Option<GovernorSummary>,
    /// How often the estimator's innovation gate opened (a measurement that
    /// did not fit the prediction), when the estimator had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator_gate_openings: Option<usize>,
}

/// Distance to the path over a run (m), over the samples with a finite state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PathDistance {
    /// Largest.
    pub max: f64,
    /// Root mean square.
    pub rmse: f64,
}

/// The reference governor over a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GovernorSummary {
    /// The governed clock reached the end of the scenario (the whole path
    /// was flown) before the cap.
    pub completed: bool,
    /// Real time the governed clock took to the end of the scenario over the
    /// scenario's duration (with `completed = false`: the run's length over
    /// it, a lower bound).
    pub time_stretch: f64,
    /// The scenario's duration (s).
    pub nominal_duration_s: f64,
    /// The governed clock at the end of the run (s).
    pub final_clock_s: f64,
    /// The longest the run could last (s).
    pub cap_s: f64,
    /// Slowest clock rate of the run.
    pub min_rate: f64,
    /// Samples at which the clock ran slower than real time.
    pub slowed_samples: usize,
}

impl Summary {
    /// Summarises a run.
    #[must_use]
    pub fn of(log: &RunLog) -> Self {
        // A diverged run's last sample may hold a non-finite state; the error
        // statistics are over the finite ones, so that every number is one.
        let samples: Vec<&Sample> = log.samples.iter().filter(|s| s.x.iter().all(|v| v.is_finite())).collect();
        let non_finite_samples = log.samples.len() - samples.len();
        let n = samples.len().max(1) as f64;
        let mut sq = [0.0; 3];
        let mut norm_sq = 0.0;
        let (mut max_err, mut t_lost) = (0.0_f64, None);
        let (mut max_tilt, mut max_rate, mut min_z) = (0.0_f64, 0.0_f64, f64::INFINITY);
        for s in &samples {
            let e = s.position_error();
            for a in 0..3 {
                sq[a] += e[a] * e[a];
            }
            let en = e.norm();
            norm_sq += en * en;
            max_err = max_err.max(en);
            if t_lost.is_none() && en > log.loss_threshold {
                t_lost = Some(s.t);
            }
            max_tilt = max_tilt.max(tilt_cosine(&s.x).clamp(-1.0, 1.0).acos().to_degrees());
            max_rate = max_rate.max(s.x.fixed_rows::<3>(quadrotor::state::WX).amax());
            min_z = min_z.min(s.x[quadrotor::state::PZ]);
        }
        let steps = &log.steps;
        let mut saturation = Saturation::default();
        for st in steps {
            if st.saturated.iter().any(|&b| b) {
                saturation.any += 1;
            }
            for (count, &b) in saturation.per_input.iter_mut().zip(&st.saturated) {
                *count += usize::from(b);
            }
            if st.rotor.iter().any(|&f| f < -1e-9 || f > log.f_max + 1e-9) {
                saturation.rotor_out_of_range += 1;
            }
        }
        saturation.fraction_any = if steps.is_empty() { 0.0 } else { saturation.any as f64 / steps.len() as f64 };
        let times: Vec<f64> = steps.iter().map(|s| s.solve_ms).collect();
        let rti = log.mode == SolverMode::Rti;
        let phase = |f: fn(&StepRecord) -> f64| rti.then(|| Stats::of(&steps.iter().map(f).collect::<Vec<_>>()));
        let lost = t_lost.is_some();
        let flipped = log.flipped();
        Self {
            status: if log.diverged { RunStatus::Diverged } else { RunStatus::Completed },
            non_finite_samples,
            scenario: log.scenario.clone(),
            solver: log.mode,
            plant: log.plant.clone(),
            qp_engine: log.qp_engine.clone(),
            steps: steps.len(),
            duration_s: samples.last().map_or(0.0, |s| s.t),
            wind_fraction: log.wind_fraction,
            rmse_m: sq.map(|v| (v / n).sqrt()),
            rmse_norm_m: (norm_sq / n).sqrt(),
            max_error_m: max_err,
            final_error_m: samples.last().map_or(0.0, |s| s.position_error().norm()),
            solve_ms: Stats::of(&times),
            prepare_ms: phase(|s| s.prepare_ms),
            feedback_ms: phase(|s| s.feedback_ms),
            sqp_iterations: IterStats::of(steps.iter().map(|s| s.sqp_iterations)),
            qp_iterations: IterStats::of(steps.iter().map(|s| s.qp_iterations)),
            feedback_factorizations: rti.then(|| IterStats::of(steps.iter().map(|s| s.feedback_factorizations))),
            max_iteration_steps: steps.iter().filter(|s| s.status == StepStatus::MaxIterations).count(),
            time_limit_steps: steps.iter().filter(|s| s.status == StepStatus::TimeLimit).count(),
            failed_steps: steps.iter().filter(|s| s.status == StepStatus::Failed).count(),
            saturation,
            lost,
            t_lost_s: t_lost,
            loss_threshold_m: log.loss_threshold,
            flipped,
            diverged: log.diverged,
            max_tilt_deg: max_tilt,
            max_rate_rad_s: max_rate,
            min_altitude_m: min_z,
            trackable: !lost && !flipped,
            constraints: log.constraints,
            faults: crate::sim::faults::summarise(log),
            recorder: log.recorder.clone(),
            path_distance_m: path_distance(&log.path_distance),
            estimator_gate_openings: log.estimator_gate_openings,
            governor: log.governor.as_ref().map(|g| {
                let end = log.samples.last().map_or(0.0, |s| s.t);
                GovernorSummary {
                    completed: g.completed_at.is_some(),
                    time_stretch: g.completed_at.unwrap_or(end) / g.nominal_duration,
                    nominal_duration_s: g.nominal_duration,
                    final_clock_s: log.samples.last().map_or(0.0, |s| s.s),
                    cap_s: g.cap,
                    min_rate: log.samples.iter().map(|s| s.s_rate).fold(1.0, f64::min),
                    slowed_samples: log.samples.iter().filter(|s| s.s_rate < 1.0).count(),
                }
            }),
        }
    }
}

fn path_distance(d: &[f64]) -> PathDistance {
    let finite: Vec<f64> = d.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return PathDistance::default();
    }
    PathDistance {
        max: finite.iter().copied().fold(0.0, f64::max),
        rmse: (finite.iter().map(|v| v * v).sum::<f64>() / finite.len() as f64).sqrt(),
    }
}

/// The reference governor per run (empty when no run had one): how much
/// longer the path took, how far off the path the vehicle was.
#[must_use]
pub fn governor_table(summaries: &[Summary]) -> String {
    let mut out = String::from(
        "| scenario | solver | plant | path done | time stretch | governed clock / duration (s) | run cap (s) | slowest rate | path distance max / RMSE (mm) |\n|---|---|---|---|---:|---|---:|---:|---|\n",
    );
    let mut any = false;
    for s in summaries {
        if let Some(g) = &s.governor {
            any = true;
            out += &format!(
                "| {} | {} | {} | {} | {:.3} | {:.2} / {:.2} | {:.2} | {:.3} | {:.1} / {:.1} |\n",
                s.scenario,
                s.solver,
                s.plant,
                if g.completed { "yes" } else { "no: stopped at the cap" },
                g.time_stretch,
                g.final_clock_s,
                g.nominal_duration_s,
                g.cap_s,
                g.min_rate,
                s.path_distance_m.max * 1e3,
                s.path_distance_m.rmse * 1e3,
            );
        }
    }
    if any { out } else { String::new() }
}

/// Header of [`markdown_table`].
const TABLE_HEADER: &str = "| scenario | solver | plant | RMSE x / y / z (mm) | max e (m) | final e (m) \
| solve ms mean / std / p50 / p99 / max | SQP it mean / max | QP it mean / max | failed / it. limit / time limit (steps) \
| sat. steps (fz/tx/ty/tz) | lost | flipped | max tilt (deg) |\n\
|---|---|---|---|---:|---:|---|---|---|---|---|---|---|---:|\n";

/// One Markdown row per run: tracking, solve time, iterations, saturation.
#[must_use]
pub fn markdown_table(summaries: &[Summary]) -> String {
    let mut out = String::from(TABLE_HEADER);
    for s in summaries {
        let t = &s.solve_ms;
        let sat = &s.saturation;
        let lost = match s.t_lost_s {
            Some(t) => format!("yes at {t:.2} s"),
            None => "no".into(),
        };
        out += &format!(
            "| {} | {} | {} | {:.2} / {:.2} / {:.2} | {:.4} | {:.4} | {:.2} / {:.2} / {:.2} / {:.2} / {:.2} \
| {:.2} / {} | {:.2} / {} | {} / {} / {} | {} ({}/{}/{}/{}) | {}{} | {} | {:.1} |\n",
            s.scenario,
            s.solver,
            s.plant,
            s.rmse_m[0] * 1e3,
            s.rmse_m[1] * 1e3,
            s.rmse_m[2] * 1e3,
            s.max_error_m,
            s.final_error_m,
            t.mean,
            t.std,
            t.p50,
            t.p99,
            t.max,
            s.sqp_iterations.mean,
            s.sqp_iterations.max,
            s.qp_iterations.mean,
            s.qp_iterations.max,
            s.failed_steps,
            s.max_iteration_steps,
            s.time_limit_steps,
            sat.any,
            sat.per_input[0],
            sat.per_input[1],
            sat.per_input[2],
            sat.per_input[3],
            lost,
            if s.diverged { " (diverged)" } else { "" },
            if s.flipped { "yes" } else { "no" },
            s.max_tilt_deg,
        );
    }
    out
}

/// RTI phases, one Markdown row per RTI run (ms, mean / p50 / p99 / max).
#[must_use]
pub fn rti_phase_table(summaries: &[Summary]) -> String {
    let mut out = String::from(
        "| scenario | plant | prepare ms mean / p50 / p99 / max | feedback ms mean / p50 / p99 / max | feedback factorisations mean / max |\n|---|---|---|---|---|\n",
    );
    let mut any = false;
    for s in summaries {
        if let (Some(p), Some(f), Some(fact)) = (&s.prepare_ms, &s.feedback_ms, &s.feedback_factorizations) {
            any = true;
            out += &format!(
                "| {} | {} | {:.3} / {:.3} / {:.3} / {:.3} | {:.3} / {:.3} / {:.3} / {:.3} | {:.2} / {} |\n",
                s.scenario, s.plant, p.mean, p.p50, p.p99, p.max, f.mean, f.p50, f.p99, f.max, fact.mean, fact.max
            );
        }
    }
    if any { out } else { String::new() }
}

/// The constrained variant's rows per run (empty when no run flew it):
/// in how many steps' plans each kind of row was at its bound, and the
/// largest soft violation.
#[must_use]
pub fn constraint_table(summaries: &[Summary]) -> String {
    let mut out = String::from(
        "| scenario | solver | plant | steps | rotor at 0 or F_max | tilt limit active | floor active | soft row violated | largest soft violation |\n|---|---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut any = false;
    for s in summaries {
        if let Some(c) = &s.constraints {
            any = true;
            out += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2e} |\n",
                s.scenario,
                s.solver,
                s.plant,
                s.steps,
                c.rotor_active_steps,
                c.tilt_active_steps,
                c.floor_active_steps,
                c.soft_violated_steps,
                c.largest_soft_violation
            );
        }
    }
    if any { out } else { String::new() }
}

/// Columns of the CSV log, in order.
pub const CSV_COLUMNS: [&str; 62] = [
    "t",
    "px",
    "py",
    "pz",
    "vx",
    "vy",
    "vz",
    "qw",
    "qx",
    "qy",
    "qz",
    "wx",
    "wy",
    "wz",
    "px_ref",
    "py_ref",
    "pz_ref",
    "vx_ref",
    "vy_ref",
    "vz_ref",
    "qw_ref",
    "qx_ref",
    "qy_ref",
    "qz_ref",
    "error",
    "fz",
    "tx",
    "ty",
    "tz",
    "f1",
    "f2",
    "f3",
    "f4",
    "solve_ms",
    "prepare_ms",
    "feedback_ms",
    "sqp_iterations",
    "qp_iterations",
    "status",
    "sat_fz",
    "sat_tx",
    "sat_ty",
    "sat_tz",
    "fext_x",
    "fext_y",
    "fext_z",
    "fext_est_x",
    "fext_est_y",
    "fext_est_z",
    "tau_est_x",
    "tau_est_y",
    "tau_est_z",
    "tilt_deg",
    "ex",
    "ey",
    "ez",
    "s",
    "s_rate",
    "path_distance",
    "scenario",
    "solver",
    "solver_error",
];

/// One row of the CSV log; its field names are [`CSV_COLUMNS`], in order.
/// The step fields are `None` (an empty cell) in the last row, after the
/// final step. Numbers are written as the shortest decimal that reads back
/// to the same `f64`.
#[derive(Serialize)]
struct CsvRow<'a> {
    t: f64,
    px: f64,
    py: f64,
    pz: f64,
    vx: f64,
    vy: f64,
    vz: f64,
    qw: f64,
    qx: f64,
    qy: f64,
    qz: f64,
    wx: f64,
    wy: f64,
    wz: f64,
    px_ref: f64,
    py_ref: f64,
    pz_ref: f64,
    vx_ref: f64,
    vy_ref: f64,
    vz_ref: f64,
    qw_ref: f64,
    qx_ref: f64,
    qy_ref: f64,
    qz_ref: f64,
    error: f64,
    fz: Option<f64>,
    tx: Option<f64>,
    ty: Option<f64>,
    tz: Option<f64>,
    f1: Option<f64>,
    f2: Option<f64>,
    f3: Option<f64>,
    f4: Option<f64>,
    solve_ms: Option<f64>,
    prepare_ms: Option<f64>,
    feedback_ms: Option<f64>,
    sqp_iterations: Option<usize>,
    qp_iterations: Option<usize>,
    status: Option<StepStatus>,
    sat_fz: Option<u8>,
    sat_tx: Option<u8>,
    sat_ty: Option<u8>,
    sat_tz: Option<u8>,
    fext_x: Option<f64>,
    fext_y: Option<f64>,
    fext_z: Option<f64>,
    /// The estimator's force and torque (empty without one).
    fext_est_x: Option<f64>,
    fext_est_y: Option<f64>,
    fext_est_z: Option<f64>,
    tau_est_x: Option<f64>,
    tau_est_y: Option<f64>,
    tau_est_z: Option<f64>,
    tilt_deg: f64,
    ex: f64,
    ey: f64,
    ez: f64,
    /// The reference's clock and its rate (`t` and 1 without a governor).
    s: f64,
    s_rate: f64,
    /// Distance to the nearest point of the path (m).
    path_distance: f64,
    scenario: &'a str,
    solver: SolverMode,
    /// Why the step failed: the solver's error or why the measurement was
    /// rejected (empty unless it did).
    solver_error: Option<&'a str>,
}

impl<'a> CsvRow<'a> {
    fn new(log: &'a RunLog, s: &Sample, index: usize, step: Option<&StepRecord>) -> Self {
        use quadrotor::{input as iu, state as is};
        let x = &s.x;
        let e = s.position_error();
        let u = |i: usize| step.map(|st| st.u[i]);
        let rotor = |i: usize| step.map(|st| st.rotor[i]);
        let sat = |i: usize| step.map(|st| u8::from(st.saturated[i]));
        let fext = |i: usize| step.map(|st| st.f_ext[i]);
        let est = |i: usize| step.and_then(|st| st.estimate).map(|e| e[i]);
        Self {
            t: s.t,
            px: x[is::PX],
            py: x[is::PY],
            pz: x[is::PZ],
            vx: x[is::VX],
            vy: x[is::VY],
            vz: x[is::VZ],
            qw: x[is::QW],
            qx: x[is::QX],
            qy: x[is::QY],
            qz: x[is::QZ],
            wx: x[is::WX],
            wy: x[is::WY],
            wz: x[is::WZ],
            px_ref: s.r_ref[0],
            py_ref: s.r_ref[1],
            pz_ref: s.r_ref[2],
            vx_ref: s.v_ref[0],
            vy_ref: s.v_ref[1],
            vz_ref: s.v_ref[2],
            qw_ref: s.q_ref[0],
            qx_ref: s.q_ref[1],
            qy_ref: s.q_ref[2],
            qz_ref: s.q_ref[3],
            error: e.norm(),
            fz: u(iu::FZ),
            tx: u(iu::TX),
            ty: u(iu::TY),
            tz: u(iu::TZ),
            f1: rotor(0),
            f2: rotor(1),
            f3: rotor(2),
            f4: rotor(3),
            solve_ms: step.map(|st| st.solve_ms),
            prepare_ms: step.map(|st| st.prepare_ms),
            feedback_ms: step.map(|st| st.feedback_ms),
            sqp_iterations: step.map(|st| st.sqp_iterations),
            qp_iterations: step.map(|st| st.qp_iterations),
            status: step.map(|st| st.status),
            sat_fz: sat(iu::FZ),
            sat_tx: sat(iu::TX),
            sat_ty: sat(iu::TY),
            sat_tz: sat(iu::TZ),
            fext_x: fext(0),
            fext_y: fext(1),
            fext_z: fext(2),
            fext_est_x: est(0),
            fext_est_y: est(1),
            fext_est_z: est(2),
            tau_est_x: est(3),
            tau_est_y: est(4),
            tau_est_z: est(5),
            tilt_deg: tilt_cosine(x).clamp(-1.0, 1.0).acos().to_degrees(),
            ex: e[0],
            ey: e[1],
            ez: e[2],
            s: s.s,
            s_rate: s.s_rate,
            path_distance: log.path_distance.get(index).copied().unwrap_or(f64::NAN),
            scenario: &log.scenario,
            solver: log.mode,
            solver_error: log
                .errors
                .binary_search_by_key(&index, |(i, _)| *i)
                .ok()
                .map(|found| log.errors[found].1.as_str()),
        }
    }
}

/// Writes the CSV log: one row per control instant `t_i`, with the state
/// and reference at `t_i` and the input held from `t_i` on (empty in the
/// last row, after the final step). Numbers are the shortest decimal that
/// reads back to the same `f64` (`1.0`, `0.01`, `1.3213455233901475e-7`).
///
/// # Errors
/// I/O errors.
pub fn write_csv(log: &RunLog, w: impl Write) -> std::io::Result<()> {
    let mut w = csv::Writer::from_writer(w);
    for (i, s) in log.samples.iter().enumerate() {
        w.serialize(CsvRow::new(log, s, i, log.steps.get(i)))?;
    }
    w.flush()
}

/// Writes the CSV log to `path`, whole or not at all.
///
/// # Errors
/// I/O errors.
pub fn write_csv_file(log: &RunLog, path: &Path) -> std::io::Result<()> {
    write_whole(path, |w| write_csv(log, w))
}

/// Writes a file whole or not at all: `write` fills a temporary file beside
/// `path` (`<path>.partial`), which is then renamed over it; on any error
/// the temporary file is removed and `path` is untouched.
///
/// # Errors
/// I/O errors of `write`, of creating, flushing or renaming the file.
pub fn write_whole(path: &Path, write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> std::io::Result<()> {
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(".partial");
    replace_whole(path, Path::new(&temporary), |temporary| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(temporary)?);
        write(&mut w)?;
        w.flush()
    })
}

/// Puts a file at `path` whole or not at all: `fill` creates and writes
/// `temporary`, which is then renamed to `path`; on any error `temporary`
/// is removed and `path` is untouched. `temporary` must be in the folder of
/// `path`, so that the rename is atomic, and `fill` must have closed it.
///
/// # Errors
/// The errors of `fill` and of the rename.
pub fn replace_whole<E: From<std::io::Error>>(
    path: &Path,
    temporary: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let result = fill(temporary).and_then(|()| std::fs::rename(temporary, path).map_err(E::from));
    if result.is_err() {
        // It may not exist (fill failed before creating it): nothing to report then.
        let _ = std::fs::remove_file(temporary);
    }
    result
}

/// The acados anchor's numbers (`data/benchmark/acados_anchor_rmse.json`,
/// copied from `../shared/anchors/acados/RESULTS.md`).
pub const ANCHOR_JSON: &str = include_str!("../data/benchmark/acados_anchor_rmse.json");

/// Per-axis RMSE bounds (mm) for the line and the circle on the `physics`
/// plant: a third of the paper's (17.6, 17.6, 12.5) and (73.2, 68, 34) mm.
pub const PHYSICS_RMSE_BOUND_MM: [(&str, [f64; 3]); 2] = [("line", [5.9, 5.9, 4.2]), ("circle", [24.0, 23.0, 11.0])];

/// The anchor's name of a solver mode (`SQP`, `SQP_RTI`).
pub(crate) fn anchor_mode(mode: SolverMode) -> &'static str {
    match mode {
        SolverMode::Sqp => "SQP",
        SolverMode::Rti => "SQP_RTI",
    }
}

/// Per-axis RMSE against the acados anchor for the `rk4`-plant runs of the
/// anchor's scenarios (they agree within 5 % or 0.05 mm), and the wind
/// runs' max and final error against the anchor's. Empty if no run matches.
#[must_use]
pub fn anchor_tables(summaries: &[Summary]) -> String {
    let Ok(anchor) = serde_json::from_str::<serde_json::Value>(ANCHOR_JSON) else {
        return String::new();
    };
    let mut track = String::from(
        "| scenario | solver | kestrel RMSE x / y / z (mm) | acados RMSE x / y / z (mm) | largest deviation (mm) | within 5 % or 0.05 mm |\n|---|---|---|---|---:|---|\n",
    );
    let mut wind = String::from(
        "| wind (m g) | solver | max e kestrel / acados (m) | final e kestrel / acados (m) | lost | flipped | max tilt (deg) |\n|---:|---|---|---|---|---|---:|\n",
    );
    let (mut n_track, mut n_wind) = (0, 0);
    for s in summaries.iter().filter(|s| s.plant == "rk4") {
        let mode = anchor_mode(s.solver);
        if let Some(f) = s.wind_fraction {
            let a = &anchor["wind"][mode][format!("{f}").as_str()];
            let (Some(am), Some(af)) = (a["max_err_m"].as_f64(), a["final_err_m"].as_f64()) else { continue };
            n_wind += 1;
            wind += &format!(
                "| {f:.2} | {} | {:.4} / {am:.3} | {:.4} / {af:.3} | {} | {} | {:.1} |\n",
                s.solver,
                s.max_error_m,
                s.final_error_m,
                if s.lost { "yes" } else { "no" },
                if s.flipped { "yes" } else { "no" },
                s.max_tilt_deg
            );
            continue;
        }
        let Some(want) = anchor["tracking"][mode][s.scenario.as_str()]["rmse_mm"].as_array() else { continue };
        let want: Vec<f64> = want.iter().filter_map(serde_json::Value::as_f64).collect();
        if want.len() != 3 {
            continue;
        }
        n_track += 1;
        let got = s.rmse_m.map(|v| v * 1e3);
        let dev = (0..3).map(|a| (got[a] - want[a]).abs()).fold(0.0, f64::max);
        let ok = (0..3).all(|a| (got[a] - want[a]).abs() <= (0.05 * want[a]).max(0.05));
        let verdict = if s.scenario == "infeasible" {
            "n/a (chaotic, compare qualitatively)".to_owned()
        } else if ok {
            "yes".to_owned()
        } else {
            "**no**".to_owned()
        };
        track += &format!(
            "| {} | {} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {dev:.3} | {verdict} |\n",
            s.scenario, s.solver, got[0], got[1], got[2], want[0], want[1], want[2]
        );
    }
    let mut physics = String::from(
        "| scenario | solver | plant | RMSE x / y / z (mm) | RMSE bound x / y / z (mm) | within | flipped | min z (m) |\n|---|---|---|---|---|---|---|---:|\n",
    );
    let mut n_physics = 0;
    for s in summaries.iter().filter(|s| s.plant == "physics") {
        let Some(bound) = PHYSICS_RMSE_BOUND_MM.iter().find(|(name, _)| *name == s.scenario).map(|(_, b)| b) else {
            continue;
        };
        n_physics += 1;
        let got = s.rmse_m.map(|v| v * 1e3);
        let ok = (0..3).all(|a| got[a] <= bound[a]) && !s.flipped;
        physics += &format!(
            "| {} | {} | {} | {:.2} / {:.2} / {:.2} | {} / {} / {} | {} | {} | {:.4} |\n",
            s.scenario,
            s.solver,
            s.plant,
            got[0],
            got[1],
            got[2],
            bound[0],
            bound[1],
            bound[2],
            if ok { "yes" } else { "**no**" },
            if s.flipped { "yes" } else { "no" },
            s.min_altitude_m
        );
    }
    let mut out = String::new();
    if n_track > 0 {
        out += &track;
    }
    if n_physics > 0 {
        if !out.is_empty() {
            out.push('\n');
        }
        out += &physics;
    }
    if n_wind > 0 {
        if !out.is_empty() {
            out.push('\n');
        }
        out += &wind;
    }
    out
}
