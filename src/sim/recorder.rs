//! The flight recorder: on every failed, non-converged or budget-capped
//! solver step of a closed-loop run, the exact input of that solve is
//! written as an instance file (`<run>/recorder/step-<k>.json`, `k` the
//! control step), up to [`RecorderConfig::cap`] files ([`DEFAULT_CAP`]).
//! `kestrel solve <file>` solves it again ([`crate::instance::solve`]).
//!
//! A file holds the OCP (horizon, step, weights, stage references, input
//! bounds, parameters per stage, `x0`, the constrained variant's numbers),
//! the settings (mode, SQP settings and tolerances, Hessian, QP engine and
//! its settings), the initial guess (`X_init`, `U_init`: the shifted plan
//! the step started from), the rest of the solver state the step started
//! from (`warm_start`: the SQP multipliers carried over by the shift, the
//! Riccati engine's warm start, and for RTI the `x̂` its preparation saw;
//! [`kestrel::warm_start`]) and what the flight's solve returned (`X`, `U`,
//! `cost`, `kkt_residual`, `status`, `recorded`).
//!
//! The state is read just before the step's solve (SQP) or before its
//! preparation (RTI: the step is prepare then feedback, and the replay
//! makes the same two calls), into a buffer allocated at the first step;
//! the replay restores it, so a warm-started step repeats bit for bit like
//! the first one. `recorded.reproducible` says so; it is false only where
//! the state could not be read: with the Clarabel engine after its first
//! QP (it keeps the scaling of that QP, which it cannot export), or a
//! non-finite state; such a file has no `warm_start` and solves from the
//! same guess with zero multipliers and a new engine. A step stopped by its time budget is written with
//! `max_iter` = the iteration at which it stopped and no time limit: the
//! replay reaches the same iterate and reports `max_iterations`.
//! [`RecorderConfig::exact_replay`] is no longer needed for exact replays;
//! it still flies every step cold (zero multipliers, no QP warm start).

use std::path::PathBuf;

use kestrel::nalgebra::SVector;
use kestrel::warm_start::{WarmStart, WarmStartError};
use serde_json::json;

use crate::benchmark::ConstrainedOcpConfig;
use crate::instance::{ConstrainedRecord, Instance, QpRecord, SolveMode, SolveSettings, WarmStartRecord};
use crate::models::quadrotor;

/// Most files one run writes by default.
pub const DEFAULT_CAP: usize = 20;

/// A scenario file's `[recorder]`: `cap` (files, default [`DEFAULT_CAP`];
/// 0 turns the recorder off) and `exact_replay` (default false).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderSettings {
    /// Most files written.
    #[serde(default = "default_cap")]
    pub cap: usize,
    /// See [`RecorderConfig::exact_replay`].
    #[serde(default)]
    pub exact_replay: bool,
}

fn default_cap() -> usize {
    DEFAULT_CAP
}

impl Default for RecorderSettings {
    fn default() -> Self {
        Self { cap: DEFAULT_CAP, exact_replay: false }
    }
}

/// Where and how a run records its failing steps.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// Folder of the files (created at the first one).
    pub dir: PathBuf,
    /// Most files written; later steps are only counted.
    pub cap: usize,
    /// The QP engine and settings the run's solver was built with (the
    /// solver does not tell).
    pub qp: QpRecord,
    /// Reset the multipliers before each solve and (by the caller's
    /// choice of engine settings) run the QP engine without warm start:
    /// every solve starts cold. Replays are exact without it; this is for
    /// flights that must not depend on the last step's state.
    pub exact_replay: bool,
}

impl RecorderConfig {
    /// Files into `dir`, at most [`DEFAULT_CAP`], no exact replay.
    #[must_use]
    pub fn new(dir: PathBuf, qp: QpRecord) -> Self {
        Self { dir, cap: DEFAULT_CAP, qp, exact_replay: false }
    }
}

/// Removes an earlier run's `step-*.json` files from `dir`, so that a run
/// replacing it (`--force`) does not mix its files with them.
///
/// # Errors
/// The file system's message.
pub fn clear(dir: &std::path::Path) -> Result<(), String> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_file() && name.starts_with("step-") && name.ends_with(".json") {
            std::fs::remove_file(&path).map_err(|e| format!("cannot remove {}: {e}", path.display()))?;
        }
    }
    Ok(())
}

/// What a run's recorder did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecorderStats {
    /// The folder.
    pub dir: PathBuf,
    /// Files written (step numbers).
    pub written: Vec<usize>,
    /// Steps to record beyond the cap (not written).
    pub not_written: usize,
    /// Files that could not be written, with the reason.
    pub write_errors: Vec<String>,
}

/// One step's outcome as the recorder writes it.
#[derive(Debug, Clone, Copy)]
pub struct StepOutcome<'a> {
    /// Control step.
    pub step: usize,
    /// Its time (s).
    pub t: f64,
    /// `max_iterations`, `time_limit` or `failed`.
    pub status: &'static str,
    /// SQP iterations the solve took (where it stopped).
    pub sqp_iterations: usize,
    /// QP iterations.
    pub qp_iterations: usize,
    /// The solver's error, for a failed step.
    pub error: Option<&'a str>,
}

/// The recorder of one run: keeps the initial guess of the current step
/// (allocated once) and writes the files.
#[derive(Debug, Clone)]
pub struct Recorder {
    config: RecorderConfig,
    xs: Vec<SVector<f64, { quadrotor::NX }>>,
    us: Vec<SVector<f64, { quadrotor::NU }>>,
    /// The rest of the solver state the current step starts from, read
    /// into a buffer allocated at the first step, or why it could not be.
    warm: WarmStart,
    warm_error: Option<WarmStartError>,
    /// The OCP's x̂ when the step began (what an RTI preparation sees).
    x0_prepare: Vec<f64>,
    stats: RecorderStats,
}

impl Recorder {
    /// For a horizon of `n` stages.
    #[must_use]
    pub fn new(config: RecorderConfig, n: usize) -> Self {
        let stats = RecorderStats { dir: config.dir.clone(), ..RecorderStats::default() };
        Self {
            xs: vec![SVector::zeros(); n + 1],
            us: vec![SVector::zeros(); n],
            config,
            warm: WarmStart::default(),
            warm_error: None,
            x0_prepare: vec![0.0; quadrotor::NX],
            stats,
        }
    }

    /// The settings.
    #[must_use]
    pub fn config(&self) -> &RecorderConfig {
        &self.config
    }

    /// Keeps the solver's iterate, the initial guess of the solve that
    /// follows, and the rest of the state it starts from; with exact
    /// replay, sets the iterate again first to reset the multipliers. Call
    /// it before the step's solve or, for RTI, before its preparation.
    pub fn before_solve(&mut self, solver: &mut quadrotor::Solver) {
        self.xs.copy_from_slice(solver.states());
        self.us.copy_from_slice(solver.inputs());
        if self.config.exact_replay {
            // A non-finite iterate is refused; the solve then fails as it would.
            let _ = solver.set_initial_guess(&self.xs, &self.us);
        }
        self.x0_prepare.copy_from_slice(solver.ocp().x0().as_slice());
        self.warm_error = solver.warm_start_into(&mut self.warm).err();
    }

    /// After the solve begun by [`Recorder::before_solve`]: writes the file
    /// of a step to record (up to the cap). `x0` is the measured state the
    /// solve got.
    pub fn after_solve(
        &mut self,
        solver: &quadrotor::Solver,
        mode: SolveMode,
        constrained: Option<&ConstrainedOcpConfig>,
        x0: &[f64],
        outcome: Option<StepOutcome<'_>>,
    ) {
        let Some(outcome) = outcome else { return };
        if self.stats.written.len() + self.stats.write_errors.len() >= self.config.cap {
            self.stats.not_written += 1;
            return;
        }
        let instance = self.instance(solver, mode, constrained, x0, &outcome);
        let file = self.config.dir.join(format!("step-{}.json", outcome.step));
        let written = std::fs::create_dir_all(&self.config.dir)
            .and_then(|()| {
                let text = serde_json::to_string_pretty(&instance).map_err(std::io::Error::other)?;
                std::fs::write(&file, text)
            })
            .map_err(|e| format!("{}: {e}", file.display()));
        match written {
            Ok(()) => self.stats.written.push(outcome.step),
            Err(e) => self.stats.write_errors.push(e),
        }
    }

    /// The recorder's account of the run.
    #[must_use]
    pub fn into_stats(self) -> RecorderStats {
        self.stats
    }

    fn instance(
        &self,
        solver: &quadrotor::Solver,
        mode: SolveMode,
        constrained: Option<&ConstrainedOcpConfig>,
        x0: &[f64],
        outcome: &StepOutcome<'_>,
    ) -> Instance {
        let ocp = solver.ocp();
        let n = ocp.horizon();
        let rows = |v: &[f64]| v.to_vec();
        let mut settings = solver.settings().clone();
        if outcome.status == "time_limit" {
            // Where the budget stopped it: the replay stops there too.
            settings.max_iter = outcome.sqp_iterations;
        }
        let (lbu, ubu) = match constrained {
            // The constrained variant has no input box; the base's is recorded.
            Some(c) => (c.base.lbu.to_vec(), c.base.ubu.to_vec()),
            None => {
                let (l, u) = ocp.input_bounds(0);
                (rows(l.as_slice()), rows(u.as_slice()))
            }
        };
        // A state a file cannot hold (non-finite) is left out: the replay
        // then starts cold.
        let warm_start = match (&self.warm_error, self.warm.is_finite()) {
            (None, true) => Some(WarmStartRecord::of(&self.warm, (mode == SolveMode::Rti).then_some(&self.x0_prepare))),
            _ => None,
        };
        let reproducible = warm_start.is_some();
        let why_not = match &self.warm_error {
            Some(e) => format!("the solver state it started from could not be read ({e})"),
            None => "the solver state it started from is not finite".to_owned(),
        };
        Instance {
            x0: x0.to_vec(),
            yref: (0..n).map(|k| rows(ocp.yref(k).as_slice())).collect(),
            yref_e: rows(ocp.yref_e().as_slice()),
            w_diag: Some(ocp.weight(0).diagonal().iter().copied().collect()),
            w_e_diag: Some(ocp.terminal_weight().diagonal().iter().copied().collect()),
            lbu: Some(lbu),
            ubu: Some(ubu),
            step: Some(ocp.step(0)),
            steps: (!ocp.is_uniform()).then(|| ocp.steps().to_vec()),
            n: Some(n),
            x: Some(solver.states().iter().map(|x| rows(x.as_slice())).collect()),
            u: Some(solver.inputs().iter().map(|u| rows(u.as_slice())).collect()),
            cost: Some(solver.cost()).filter(|c| c.is_finite()),
            kkt_residual: Some(solver.residuals().max()).filter(|r| r.is_finite()).map(|r| json!(r)),
            status: Some(json!(outcome.status)),
            sqp_iterations: Some(json!(outcome.sqp_iterations)),
            qp_iterations: Some(json!(outcome.qp_iterations)),
            qp_engine: Some(json!(solver.engine_name())),
            ocp: Some(json!(if constrained.is_some() { "constrained" } else { "nominal" })),
            parameters: Some((0..n).map(|k| rows(ocp.parameters(k).as_slice())).collect()),
            constrained: constrained.map(ConstrainedRecord::of),
            settings: Some(SolveSettings::new(mode, &settings, self.config.qp.clone())),
            x_init: Some(self.xs.iter().map(|x| rows(x.as_slice())).collect()),
            u_init: Some(self.us.iter().map(|u| rows(u.as_slice())).collect()),
            recorded: Some(json!({
                "step": outcome.step,
                "t": outcome.t,
                "status": outcome.status,
                "error": outcome.error,
                "reproducible": reproducible,
                "note": if reproducible {
                    "the file holds the solver state the step started from (`warm_start`): `kestrel solve` on it repeats the step bit for bit".to_owned()
                } else {
                    format!("{why_not}: `kestrel solve` solves the same problem from the same guess, with zero multipliers and a cold QP")
                },
                "time_limit_ms": solver.settings().time_limit.map(|d| d.as_secs_f64() * 1e3),
            })),
            warm_start,
            ..Instance::default()
        }
    }
}
