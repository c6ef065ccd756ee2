//! Fault injection in the closed loop (a scenario file's `[faults]`) and
//! the loop's fallback when a period has no valid solution.
//!
//! Measurement faults, each at listed times (s, rounded to the nearest
//! control instant):
//!
//! * `nan_measurement_at`: the measured position `px` is NaN; the
//!   controller rejects the state with a typed error and does not solve;
//! * `stale_at`: the sensor delivers the previous measurement again, with
//!   its timestamp; the loop sees the timestamp repeat and does not solve;
//! * `dropped_period_at`: the controller does not run in that period (a
//!   missed deadline): no measurement is read, nothing is solved.
//!
//! A period without a valid solution (one of these faults, or a failed
//! solver step) applies the **fallback**: for the first
//! [`DEFAULT_HOVER_AFTER`] (or `hover_after`) consecutive such periods the
//! next input of the last valid plan (the plan is shifted by one period
//! each time, so the vehicle flies the plan on), after that hover
//! (`[m g, 0, 0, 0]`), clipped to the input bounds. The next valid solution
//! ends the outage.
//!
//! Random measurement faults (`[faults.random]`): every control period
//! after the first that has no listed fault gets one with probability
//! `rate`, of a kind drawn uniformly from `kinds`, from a generator seeded
//! with `seed`: the same seed gives the same faults.
//!
//! Plant fault (`[faults.rotor]`, physics plant only): from time `from`,
//! rotor `rotor` (1..4) gives at most `fraction` of its full thrust.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::models::quadrotor;
use crate::sim::closed_loop::{RunLog, StepStatus};
use crate::sim::plant::State;

/// Consecutive periods without a valid solution that fly the last valid
/// plan before the loop switches to hover (0.1 s at 100 Hz).
pub const DEFAULT_HOVER_AFTER: usize = 10;

/// A measurement or timing fault of one control period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// The measured state had a NaN entry.
    NanMeasurement,
    /// The measurement repeated the previous one (same timestamp).
    StaleMeasurement,
    /// The controller did not run in this period.
    DroppedPeriod,
}

impl FaultKind {
    /// Its name in `[faults.random] kinds`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::NanMeasurement => "nan_measurement",
            Self::StaleMeasurement => "stale",
            Self::DroppedPeriod => "dropped_period",
        }
    }

    /// The scenario key that injects it at listed times.
    #[must_use]
    pub fn key(self) -> &'static str {
        match self {
            Self::NanMeasurement => "nan_measurement_at",
            Self::StaleMeasurement => "stale_at",
            Self::DroppedPeriod => "dropped_period_at",
        }
    }
}

/// Which input a period without a valid solution applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// The next input of the last valid plan.
    LastPlan,
    /// Hover, after [`FaultPlan::hover_after`] periods in a row. (Within
    /// them, a last plan without a finite input already gives hover: the
    /// controller's own fallback.)
    Hover,
}

/// One rotor limited to a fraction of its thrust from a given time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RotorFault {
    /// Rotor number, 1..4 (the "+" frame: 1 on +x, 2 on +y, 3 on −x, 4 on −y).
    pub rotor: usize,
    /// Largest thrust it gives, as a fraction of F_max (0: dead).
    pub fraction: f64,
    /// Time from which it is limited (s).
    pub from: f64,
}

/// Measurement faults at random periods (`[faults.random]`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RandomFaults {
    /// Probability that a period gets a fault, in [0, 1].
    pub rate: f64,
    /// Seed of the draws.
    pub seed: u64,
    /// The kinds drawn from, uniformly (none twice, at least one).
    pub kinds: Vec<FaultKind>,
}

/// The faults a scenario injects (`[faults]` of a scenario file).
#[derive(Debug, Clone, PartialEq)]
pub struct FaultPlan {
    /// Times (s) of measurements with a NaN.
    pub nan_measurement_at: Vec<f64>,
    /// Times (s) of stale measurements.
    pub stale_at: Vec<f64>,
    /// Times (s) of dropped control periods.
    pub dropped_period_at: Vec<f64>,
    /// Consecutive periods without a valid solution that fly the last
    /// plan before hover.
    pub hover_after: usize,
    /// The plant fault, if any.
    pub rotor: Option<RotorFault>,
    /// Measurement faults at random periods, if any.
    pub random: Option<RandomFaults>,
}

impl Default for FaultPlan {
    fn default() -> Self {
        Self {
            nan_measurement_at: Vec::new(),
            stale_at: Vec::new(),
            dropped_period_at: Vec::new(),
            hover_after: DEFAULT_HOVER_AFTER,
            rotor: None,
            random: None,
        }
    }
}

/// A `[faults]` entry that is wrong: the dotted key and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}`: {reason}")]
pub struct FaultError {
    /// Dotted key (`faults.stale_at`).
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

/// `[faults]` as written in a scenario file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFaults {
    #[serde(default)]
    nan_measurement_at: Vec<f64>,
    #[serde(default)]
    stale_at: Vec<f64>,
    #[serde(default)]
    dropped_period_at: Vec<f64>,
    hover_after: Option<i64>,
    rotor: Option<RawRotorFault>,
    random: Option<RawRandomFaults>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRandomFaults {
    rate: f64,
    #[serde(default = "default_random_seed")]
    seed: u64,
    kinds: Option<Vec<String>>,
}

fn default_random_seed() -> u64 {
    1
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRotorFault {
    rotor: i64,
    fraction: f64,
    from: f64,
}

impl RawFaults {
    /// Checks the values that do not depend on the run (finite times,
    /// rotor number, fraction).
    pub(crate) fn resolve(self) -> Result<FaultPlan, FaultError> {
        let bad = |key: &str, reason: String| FaultError { key: format!("faults.{key}"), reason };
        for (key, times) in [
            ("nan_measurement_at", &self.nan_measurement_at),
            ("stale_at", &self.stale_at),
            ("dropped_period_at", &self.dropped_period_at),
        ] {
            if let Some(t) = times.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
                return Err(bad(key, format!("times must be finite and >= 0 s, got {t}")));
            }
        }
        let hover_after = match self.hover_after {
            None => DEFAULT_HOVER_AFTER,
            Some(n) if (0..=1_000_000).contains(&n) => n as usize,
            Some(n) => return Err(bad("hover_after", format!("must be a number of periods in 0..=1000000, got {n}"))),
        };
        let rotor = match self.rotor {
            None => None,
            Some(r) => {
                if !(1..=4).contains(&r.rotor) {
                    return Err(bad("rotor.rotor", format!("must be 1, 2, 3 or 4, got {}", r.rotor)));
                }
                if !(r.fraction.is_finite() && (0.0..=1.0).contains(&r.fraction)) {
                    return Err(bad("rotor.fraction", format!("must be in [0, 1], got {}", r.fraction)));
                }
                if !(r.from.is_finite() && r.from >= 0.0) {
                    return Err(bad("rotor.from", format!("must be finite and >= 0 s, got {}", r.from)));
                }
                Some(RotorFault { rotor: r.rotor as usize, fraction: r.fraction, from: r.from })
            }
        };
        let random = match self.random {
            None => None,
            Some(r) => {
                if !(r.rate.is_finite() && (0.0..=1.0).contains(&r.rate)) {
                    return Err(bad("random.rate", format!("must be a probability in [0, 1], got {}", r.rate)));
                }
                let all = [FaultKind::NanMeasurement, FaultKind::StaleMeasurement, FaultKind::DroppedPeriod];
                let kinds = match r.kinds {
                    None => all.to_vec(),
                    Some(names) => {
                        let mut kinds = Vec::new();
                        for name in &names {
                            let kind = all.into_iter().find(|k| k.name() == name).ok_or_else(|| {
                                bad(
                                    "random.kinds",
                                    format!("unknown fault `{name}` (known: nan_measurement, stale, dropped_period)"),
                                )
                            })?;
                            if kinds.contains(&kind) {
                                return Err(bad("random.kinds", format!("`{name}` is listed twice")));
                            }
                            kinds.push(kind);
                        }
                        if kinds.is_empty() {
                            return Err(bad("random.kinds", "lists no fault".into()));
                        }
                        kinds
                    }
                };
                Some(RandomFaults { rate: r.rate, seed: r.seed, kinds })
            }
        };
        Ok(FaultPlan {
            nan_measurement_at: self.nan_measurement_at,
            stale_at: self.stale_at,
            dropped_period_at: self.dropped_period_at,
            hover_after,
            rotor,
            random,
        })
    }
}

impl FaultPlan {
    /// Whether it injects any measurement fault.
    #[must_use]
    pub fn has_measurement_faults(&self) -> bool {
        !(self.nan_measurement_at.is_empty() && self.stale_at.is_empty() && self.dropped_period_at.is_empty())
            || self.random.as_ref().is_some_and(|r| r.rate > 0.0)
    }

    /// The fault of each of `steps` control steps of period `dt`: a time
    /// `t` is the step `round(t / dt)`.
    ///
    /// # Errors
    /// [`FaultError`] for a time at or after the end of the run, for two
    /// faults in the same period (they would not be counted apart), and for
    /// a stale measurement at `t = 0` (there is no earlier one).
    pub fn schedule(&self, dt: f64, steps: usize) -> Result<Vec<Option<FaultKind>>, FaultError> {
        let mut schedule: Vec<Option<FaultKind>> = vec![None; steps];
        for (kind, times) in [
            (FaultKind::NanMeasurement, &self.nan_measurement_at),
            (FaultKind::StaleMeasurement, &self.stale_at),
            (FaultKind::DroppedPeriod, &self.dropped_period_at),
        ] {
            let key = format!("faults.{}", kind.key());
            for &t in times {
                let i = (t / dt).round();
                if i >= steps as f64 {
                    return Err(FaultError {
                        key,
                        reason: format!("t = {t} s is not before the end of the run ({} s)", steps as f64 * dt),
                    });
                }
                // In range: a whole number below `steps`.
                let i = i as usize;
                if kind == FaultKind::StaleMeasurement && i == 0 {
                    return Err(FaultError { key, reason: "t = 0 has no earlier measurement to repeat".into() });
                }
                if let Some(other) = schedule[i] {
                    return Err(FaultError {
                        key,
                        reason: format!(
                            "t = {t} s falls in the control period of step {i}, which already has a fault from `faults.{}`",
                            other.key()
                        ),
                    });
                }
                schedule[i] = Some(kind);
            }
        }
        if let Some(random) = &self.random {
            use rand::{Rng, SeedableRng};
            let mut rng = rand::rngs::StdRng::seed_from_u64(random.seed);
            // Step 0 is the first measurement: nothing to repeat, nothing
            // planned to fall back on.
            for slot in schedule.iter_mut().skip(1) {
                // Both draws every period, so that a listed fault does not
                // shift the random ones after it.
                let hit = rng.random::<f64>() < random.rate;
                let kind = random.kinds[rng.random_range(0..random.kinds.len())];
                if hit && slot.is_none() {
                    *slot = Some(kind);
                }
            }
        }
        Ok(schedule)
    }
}

/// What the controller receives in one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delivery {
    /// A measurement and its timestamp (s).
    Measurement(State, f64),
    /// Nothing: the period is dropped.
    Dropped,
}

/// Applies a [`FaultPlan`] to the measurements of one run and keeps the
/// fallback's outage counter. Allocates only in [`FaultInjector::new`].
#[derive(Debug, Clone)]
pub struct FaultInjector {
    schedule: Vec<Option<FaultKind>>,
    hover_after: usize,
    last: Option<(State, f64)>,
    last_stamp: Option<f64>,
    outage: usize,
}

impl FaultInjector {
    /// For `steps` periods of `dt`; no plan injects nothing.
    ///
    /// # Errors
    /// As [`FaultPlan::schedule`].
    pub fn new(plan: Option<&FaultPlan>, dt: f64, steps: usize) -> Result<Self, FaultError> {
        let (schedule, hover_after) = match plan {
            Some(p) => (p.schedule(dt, steps)?, p.hover_after),
            None => (vec![None; steps], DEFAULT_HOVER_AFTER),
        };
        Ok(Self { schedule, hover_after, last: None, last_stamp: None, outage: 0 })
    }

    /// What the controller receives at step `i` when the sensor reads `x`
    /// at time `t`.
    pub fn deliver(&mut self, i: usize, x: State, t: f64) -> Delivery {
        let delivery = match self.schedule.get(i).copied().flatten() {
            Some(FaultKind::DroppedPeriod) => return Delivery::Dropped,
            Some(FaultKind::StaleMeasurement) => {
                let (x, t) = self.last.unwrap_or((x, t));
                Delivery::Measurement(x, t)
            }
            Some(FaultKind::NanMeasurement) => {
                let mut x = x;
                x[quadrotor::state::PX] = f64::NAN;
                Delivery::Measurement(x, t)
            }
            None => Delivery::Measurement(x, t),
        };
        if let Delivery::Measurement(x, t) = delivery {
            self.last = Some((x, t));
        }
        delivery
    }

    /// Classifies a delivered measurement: stale if its timestamp is not
    /// newer than the last one the loop accepted, NaN if an entry is not
    /// finite, else fine (`None`). Accepts the timestamp when fine.
    pub fn check(&mut self, x: &State, stamp: f64) -> Option<FaultKind> {
        if self.last_stamp.is_some_and(|last| stamp <= last) {
            return Some(FaultKind::StaleMeasurement);
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Some(FaultKind::NanMeasurement);
        }
        self.last_stamp = Some(stamp);
        None
    }

    /// Records whether this period had a valid solution; for one without,
    /// says which fallback applies: the last plan for the first
    /// `hover_after` periods of an outage, hover after that.
    pub fn period(&mut self, valid: bool) -> Option<Fallback> {
        if valid {
            self.outage = 0;
            return None;
        }
        self.outage += 1;
        Some(if self.outage > self.hover_after { Fallback::Hover } else { Fallback::LastPlan })
    }
}

/// Fault counts and outcome of a run, for the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultSummary {
    /// Measurements with a NaN.
    pub nan_measurement: usize,
    /// Stale measurements.
    pub stale_measurement: usize,
    /// Dropped control periods.
    pub dropped_period: usize,
    /// Periods that flew the last valid plan's next input.
    pub fallback_last_plan: usize,
    /// Periods that hovered.
    pub fallback_hover: usize,
    /// Failed solver steps (not counting the faults above).
    pub solver_failures: usize,
    /// The plant fault and how the run went from it on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotor: Option<RotorOutcome>,
}

/// How far the controller got after a rotor fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RotorOutcome {
    /// The fault.
    pub fault: RotorFault,
    /// The position error exceeded the loss threshold after the fault.
    pub lost: bool,
    /// When it first did (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t_lost_s: Option<f64>,
    /// Largest position error from the fault on (m).
    pub max_error_after_m: f64,
    /// The run was stopped (error above the divergence threshold).
    pub diverged: bool,
}

/// The fault counts of `log`, if it injected faults, fell back or failed.
#[must_use]
pub fn summarise(log: &RunLog) -> Option<FaultSummary> {
    let count = |kind: FaultKind| log.steps.iter().filter(|s| s.fault == Some(kind)).count();
    let fallback = |f: Fallback| log.steps.iter().filter(|s| s.fallback == Some(f)).count();
    let rotor = log.rotor_fault.map(|fault| {
        let (mut max_err, mut t_lost) = (0.0_f64, None);
        for s in log.samples.iter().filter(|s| s.t >= fault.from && s.x.iter().all(|v| v.is_finite())) {
            let e = s.position_error().norm();
            max_err = max_err.max(e);
            if t_lost.is_none() && e > log.loss_threshold {
                t_lost = Some(s.t);
            }
        }
        RotorOutcome {
            fault,
            lost: t_lost.is_some() || log.diverged,
            t_lost_s: t_lost,
            max_error_after_m: max_err,
            diverged: log.diverged,
        }
    });
    let summary = FaultSummary {
        nan_measurement: count(FaultKind::NanMeasurement),
        stale_measurement: count(FaultKind::StaleMeasurement),
        dropped_period: count(FaultKind::DroppedPeriod),
        fallback_last_plan: fallback(Fallback::LastPlan),
        fallback_hover: fallback(Fallback::Hover),
        solver_failures: log.steps.iter().filter(|s| s.status == StepStatus::Failed && s.fault.is_none()).count(),
        rotor,
    };
    let any =
        summary.nan_measurement + summary.stale_measurement + summary.dropped_period + summary.solver_failures > 0;
    (any || summary.rotor.is_some()).then_some(summary)
}

/// A Markdown table of the runs with faults: counts by kind, fallbacks,
/// rotor fault outcome; empty when no run had any.
#[must_use]
pub fn markdown_table(runs: &[(String, Option<FaultSummary>)]) -> String {
    let mut out = String::new();
    for (name, s) in runs {
        let Some(s) = s else { continue };
        if out.is_empty() {
            out.push_str(
                "| run | NaN meas. | stale meas. | dropped periods | solver failures | fallback last plan / hover | rotor fault | lost after it | max e after it (m) |\n\
                 |---|---:|---:|---:|---:|---|---|---|---:|\n",
            );
        }
        let (rotor, lost, max_e) = match &s.rotor {
            None => ("none".to_owned(), "-".to_owned(), "-".to_owned()),
            Some(r) => (
                format!("rotor {} at {:.0} % from {:.2} s", r.fault.rotor, 100.0 * r.fault.fraction, r.fault.from),
                match (r.t_lost_s, r.diverged) {
                    (Some(t), _) => format!("yes at {t:.2} s"),
                    (None, true) => "yes (diverged)".to_owned(),
                    (None, false) => "no".to_owned(),
                },
                format!("{:.3}", r.max_error_after_m),
            ),
        };
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} / {} | {rotor} | {lost} | {max_e} |\n",
            s.nan_measurement,
            s.stale_measurement,
            s.dropped_period,
            s.solver_failures,
            s.fallback_last_plan,
            s.fallback_hover
        ));
    }
    out
}

/// Picks the steps of one kind of marker.
type StepFilter = fn(&crate::sim::StepRecord) -> bool;

/// Writes `faults.png` into `dir`: the position error over time with a
/// marker per fault (by kind), per fallback to hover and per failed solver
/// step, and the rotor fault's start. Returns the file.
///
/// # Errors
/// A message from the drawing backend.
pub fn write_timeline(log: &RunLog, dir: &Path) -> Result<PathBuf, String> {
    use plotters::prelude::*;
    crate::report::plot::register_font().map_err(|e| e.to_string())?;
    let file = dir.join("faults.png");
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(&file, (1100, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let t: Vec<f64> = log.samples.iter().map(|s| s.t).collect();
        let e: Vec<f64> = log
            .samples
            .iter()
            .map(|s| s.position_error().norm())
            .map(|v| if v.is_finite() { v } else { 0.0 })
            .collect();
        let t_end = t.last().copied().unwrap_or(1.0).max(log.control_period);
        // Scaled to the error, so that a small one is visible; the loss
        // threshold is drawn when it is in range.
        let e_max = e.iter().copied().fold(1e-4, f64::max) * 1.25;
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("Faults: {} · {} · {} plant", log.scenario, log.mode, log.plant), ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, 0.0..e_max)?;
        chart.configure_mesh().x_desc("t (s)").y_desc("|r - r_des| (m)").draw()?;
        chart
            .draw_series(LineSeries::new(t.iter().copied().zip(e.iter().copied()), RGBColor(31, 119, 180)))?
            .label("position error")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(31, 119, 180)));
        if log.loss_threshold < e_max {
            chart
                .draw_series(LineSeries::new([(0.0, log.loss_threshold), (t_end, log.loss_threshold)], BLACK.mix(0.4)))?
                .label("loss threshold")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.mix(0.4)));
        }
        let kinds: [(&str, RGBColor, StepFilter); 5] = [
            ("NaN measurement", RGBColor(214, 39, 40), |s| s.fault == Some(FaultKind::NanMeasurement)),
            ("stale measurement", RGBColor(255, 127, 14), |s| s.fault == Some(FaultKind::StaleMeasurement)),
            ("dropped period", RGBColor(148, 103, 189), |s| s.fault == Some(FaultKind::DroppedPeriod)),
            ("solver failure", RGBColor(140, 86, 75), |s| s.status == StepStatus::Failed && s.fault.is_none()),
            ("hover fallback", RGBColor(44, 160, 44), |s| s.fallback == Some(Fallback::Hover)),
        ];
        for (row, (label, color, pick)) in kinds.into_iter().enumerate() {
            // Each kind on its own band near the top, so markers do not hide each other.
            let y = e_max * (0.95 - 0.05 * row as f64);
            let points: Vec<(f64, f64)> = log
                .steps
                .iter()
                .enumerate()
                .filter(|(_, s)| pick(s))
                .map(|(i, _)| (i as f64 * log.control_period, y))
                .collect();
            if points.is_empty() {
                continue;
            }
            chart
                .draw_series(points.into_iter().map(|p| Circle::new(p, 4, color.filled())))?
                .label(label)
                .legend(move |(x, y)| Circle::new((x + 8, y), 4, color.filled()));
        }
        if let Some(r) = &log.rotor_fault {
            let color = RGBColor(23, 190, 207);
            chart
                .draw_series(LineSeries::new([(r.from, 0.0), (r.from, e_max)], color.stroke_width(2)))?
                .label(format!("rotor {} limited to {:.0} %", r.rotor, 100.0 * r.fraction))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| format!("{}: {e}", file.display()))?;
    Ok(file)
}
