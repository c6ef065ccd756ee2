//! What a control loop needs around the [`Solver`]: references filled by
//! name from a time-parameterised signal, the warm start, clipping to the
//! input bounds and a fallback when a step fails.
//!
//! ```ignore
//! let mut refs = References::for_model::<Car, 4, 2, 1>(&["x", "y"], &["x", "y", "v"])?;
//! let mut controller = Controller::new(solver, ControllerSettings::rti(0.05, SVector::zeros()))?;
//! controller.reset(&x_hat, &SVector::zeros())?;
//! loop {
//!     let t = clock();
//!     refs.fill(controller.begin_step()?, |k| t + k as f64 * h, |t, out| path.sample_into(t, out))?;
//!     controller.prepare();               // RTI: before the measurement arrives
//!     let control = controller.feedback(&measure()); // never fails: a fallback input on error
//!     actuate(&control.u);
//! }
//! ```
//!
//! Everything here allocates only at construction.

use nalgebra::SVector;

use crate::model::Model;
use crate::ocp::{Ocp, OcpError};
use crate::sqp::{SolveReport, Solver, SolverError};

/// Why a reference layout or controller was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// A name that the layout does not have.
    #[error("`{name}` is not one of the {what}: {known}")]
    UnknownName {
        /// The name asked for.
        name: String,
        /// Which list was searched.
        what: &'static str,
        /// The names that exist, comma-separated.
        known: String,
    },
    /// A name listed twice.
    #[error("`{name}` is listed twice among the {what}")]
    DuplicateName {
        /// The name.
        name: String,
        /// Which list.
        what: &'static str,
    },
    /// A value that must be finite is not.
    #[error("`{what}` must be finite, got {value}")]
    NonFinite {
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// The references do not fit the OCP's cost outputs.
    #[error(transparent)]
    Ocp(#[from] OcpError),
    /// The solver rejected a warm start.
    #[error(transparent)]
    Solver(#[from] SolverError),
}

fn check_unique(what: &'static str, names: &[&str]) -> Result<Vec<String>, ControlError> {
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            return Err(ControlError::DuplicateName { name: (*name).to_owned(), what });
        }
    }
    Ok(names.iter().map(|n| (*n).to_owned()).collect())
}

fn position(names: &[String], name: &str) -> Option<usize> {
    names.iter().position(|n| n == name)
}

/// Fills the stage references `yref_k` and the terminal reference `yref_e`
/// of an [`Ocp`] by name, from a signal sampled at each node's time.
///
/// The stage and terminal cost outputs have names (for `y = [x; u]`, the
/// state names then the input names: [`References::for_model`]); the signal
/// has named channels. Each channel is written into the stage and the
/// terminal output of the same name where they exist; outputs that no
/// channel names keep a constant value ([`References::set_constant`], 0 at
/// first). Names are resolved once, here; filling compares no strings and
/// allocates nothing.
#[derive(Debug, Clone)]
pub struct References {
    stage_names: Vec<String>,
    terminal_names: Vec<String>,
    channel_names: Vec<String>,
    /// Per channel: its stage row and its terminal row, where it has one.
    stage_rows: Vec<Option<usize>>,
    terminal_rows: Vec<Option<usize>>,
    stage: Vec<f64>,
    terminal: Vec<f64>,
    channels: Vec<f64>,
}

impl References {
    /// A layout with the given output and channel names.
    ///
    /// # Errors
    /// [`ControlError::DuplicateName`] in any list, or
    /// [`ControlError::UnknownName`] for a channel that names no output.
    pub fn new(stage_outputs: &[&str], terminal_outputs: &[&str], channels: &[&str]) -> Result<Self, ControlError> {
        let stage_names = check_unique("stage outputs", stage_outputs)?;
        let terminal_names = check_unique("terminal outputs", terminal_outputs)?;
        let channel_names = check_unique("signal channels", channels)?;
        let stage_rows: Vec<_> = channel_names.iter().map(|c| position(&stage_names, c)).collect();
        let terminal_rows: Vec<_> = channel_names.iter().map(|c| position(&terminal_names, c)).collect();
        for ((name, stage), terminal) in channel_names.iter().zip(&stage_rows).zip(&terminal_rows) {
            if stage.is_none() && terminal.is_none() {
                return Err(ControlError::UnknownName {
                    name: name.clone(),
                    what: "stage or terminal outputs",
                    known: stage_names.iter().chain(&terminal_names).cloned().collect::<Vec<_>>().join(", "),
                });
            }
        }
        Ok(Self {
            stage: vec![0.0; stage_names.len()],
            terminal: vec![0.0; terminal_names.len()],
            channels: vec![0.0; channel_names.len()],
            stage_names,
            terminal_names,
            channel_names,
            stage_rows,
            terminal_rows,
        })
    }

    /// The layout of a tracking cost on `y = [x; u]` (every state, then
    /// every input, as `M` names them) with the terminal output made of the
    /// states `terminal_states`, in that order.
    ///
    /// # Errors
    /// As [`References::new`], and [`ControlError::UnknownName`] for a
    /// terminal name that is not a state of `M`.
    pub fn for_model<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
        terminal_states: &[&str],
        channels: &[&str],
    ) -> Result<Self, ControlError> {
        if let Some(name) = terminal_states.iter().find(|n| !M::STATE_NAMES.contains(n)) {
            return Err(ControlError::UnknownName {
                name: (*name).to_owned(),
                what: "states",
                known: M::STATE_NAMES.join(", "),
            });
        }
        let stage: Vec<&str> = M::STATE_NAMES.iter().chain(M::INPUT_NAMES.iter()).copied().collect();
        Self::new(&stage, terminal_states, channels)
    }

    /// Sets output `name` to `value` in every stage (and at the terminal
    /// node, if it has an output of that name) unless a channel overwrites
    /// it: e.g. the hover thrust as the input reference.
    ///
    /// # Errors
    /// [`ControlError::UnknownName`], or [`ControlError::NonFinite`].
    pub fn set_constant(&mut self, name: &str, value: f64) -> Result<(), ControlError> {
        if !value.is_finite() {
            return Err(ControlError::NonFinite { what: "reference value", value });
        }
        let (stage, terminal) = (position(&self.stage_names, name), position(&self.terminal_names, name));
        if stage.is_none() && terminal.is_none() {
            return Err(ControlError::UnknownName {
                name: name.to_owned(),
                what: "stage or terminal outputs",
                known: self.stage_names.iter().chain(&self.terminal_names).cloned().collect::<Vec<_>>().join(", "),
            });
        }
        // Rows are positions in the name lists, which have the values' lengths.
        if let Some(row) = stage {
            self.stage[row] = value;
        }
        if let Some(row) = terminal {
            self.terminal[row] = value;
        }
        Ok(())
    }

    /// The signal channel names, in the order the signal writes them.
    #[must_use]
    pub fn channels(&self) -> &[String] {
        &self.channel_names
    }

    /// Writes the references of every node of `ocp`: node `k` (stages
    /// `0..N`, then the terminal node `N`) is sampled at `time_of(k)`;
    /// `signal(t, out)` writes the channel values at time `t` into `out`
    /// (in [`References::channels`] order).
    ///
    /// # Errors
    /// [`ControlError::Ocp`] when the layout does not match the OCP's cost
    /// outputs or the signal gave a non-finite value (the stage is named);
    /// the stages before it are already written then.
    pub fn fill<const NX: usize, const NU: usize, const NP: usize>(
        &mut self,
        ocp: &mut Ocp<NX, NU, NP>,
        time_of: impl Fn(usize) -> f64,
        mut signal: impl FnMut(f64, &mut [f64]),
    ) -> Result<(), ControlError> {
        let n = ocp.horizon();
        for k in 0..=n {
            signal(time_of(k), &mut self.channels);
            let (rows, values) =
                if k < n { (&self.stage_rows, &mut self.stage) } else { (&self.terminal_rows, &mut self.terminal) };
            for (row, value) in rows.iter().zip(&self.channels) {
                if let Some(row) = row {
                    // `row` is a position in the names of `values` (References::new).
                    values[*row] = *value;
                }
            }
            if k < n {
                ocp.set_yref(k, &self.stage)?;
            } else {
                ocp.set_yref_e(&self.terminal)?;
            }
        }
        Ok(())
    }
}

/// SQP to convergence or the real-time iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// [`Solver::solve`] on each measurement.
    Sqp,
    /// [`Solver::prepare`] before the measurement, [`Solver::feedback`] after.
    Rti,
}

/// How a [`Controller`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerSettings<const NU: usize> {
    /// SQP or RTI.
    pub mode: Mode,
    /// Time between control steps (s): the warm start shifts by it.
    pub control_period: f64,
    /// Applied when a step fails and the last plan has no finite input
    /// (e.g. hover), clipped to the input bounds like any other input.
    pub safe_input: SVector<f64, NU>,
}

impl<const NU: usize> ControllerSettings<NU> {
    /// Real-time iterations every `control_period` seconds.
    #[must_use]
    pub fn rti(control_period: f64, safe_input: SVector<f64, NU>) -> Self {
        Self { mode: Mode::Rti, control_period, safe_input }
    }

    /// SQP to convergence every `control_period` seconds.
    #[must_use]
    pub fn sqp(control_period: f64, safe_input: SVector<f64, NU>) -> Self {
        Self { mode: Mode::Sqp, control_period, safe_input }
    }
}

/// Where the applied input came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputSource {
    /// The first input of this step's solution.
    Solution,
    /// The step failed: the first input of the last plan, shifted to now.
    LastPlan,
    /// The step failed and the last plan had no finite input:
    /// [`ControllerSettings::safe_input`].
    SafeInput,
}

/// The outcome of one control step. Always carries an input to apply.
#[derive(Debug, Clone, PartialEq)]
pub struct Control<const NU: usize> {
    /// The input to apply, inside the input bounds of stage 0.
    pub u: SVector<f64, NU>,
    /// Per input: at (within 1e-6 of its range of) a bound.
    pub saturated: [bool; NU],
    /// Where `u` came from.
    pub source: InputSource,
    /// The solver's report, or why the step failed.
    pub result: Result<SolveReport, SolverError>,
    /// The report of this step's [`Controller::prepare`] (RTI only).
    pub prepared: Option<SolveReport>,
}

/// Clips `u` into `[lower, upper]` in place and says which entries are at a
/// bound (within `1e-6` of the range; exactly at it for a zero range).
pub fn clip_to_bounds<const NU: usize>(
    u: &mut SVector<f64, NU>,
    lower: &SVector<f64, NU>,
    upper: &SVector<f64, NU>,
) -> [bool; NU] {
    let mut saturated = [false; NU];
    for j in 0..NU {
        u[j] = u[j].clamp(lower[j], upper[j]);
        let tol = 1e-6 * (upper[j] - lower[j]);
        saturated[j] = u[j] - lower[j] < tol || upper[j] - u[j] < tol;
    }
    saturated
}

/// A [`Solver`] run as a controller: cold start once, then each step
/// shifts the last solution forward by the control period
/// ([`Solver::shift_with_prediction`]), solves, clips the input to the
/// bounds, and falls back when the solve fails:
///
/// 1. the first input of the last plan, shifted to the current time (the
///    solver keeps its shifted iterate when a solve fails), if finite;
/// 2. otherwise [`ControllerSettings::safe_input`].
///
/// Either is clipped to the input bounds. The error is kept in
/// [`Control::result`], so the loop can count and log failures; the next
/// step starts from the shifted plan again.
#[derive(Debug)]
pub struct Controller<M, const NX: usize, const NU: usize, const NP: usize> {
    solver: Solver<M, NX, NU, NP>,
    settings: ControllerSettings<NU>,
    /// Whether the next step shifts (false right after a cold start).
    started: bool,
    prepared: Option<Result<SolveReport, SolverError>>,
}

impl<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize> Controller<M, NX, NU, NP> {
    /// Wraps `solver`.
    ///
    /// # Errors
    /// [`ControlError::NonFinite`] for a control period that is not
    /// positive and finite or a non-finite safe input.
    pub fn new(solver: Solver<M, NX, NU, NP>, settings: ControllerSettings<NU>) -> Result<Self, ControlError> {
        let period = settings.control_period;
        if !(period.is_finite() && period > 0.0) {
            return Err(ControlError::NonFinite { what: "control period (positive)", value: period });
        }
        if let Some(value) = settings.safe_input.iter().find(|v| !v.is_finite()) {
            return Err(ControlError::NonFinite { what: "safe input", value: *value });
        }
        Ok(Self { solver, settings, started: false, prepared: None })
    }

    /// Cold start: every node at `x`, every input `u`; the next step does
    /// not shift. Call it before the first step and whenever the plan is
    /// no longer meaningful (e.g. after a reset of the vehicle).
    ///
    /// # Errors
    /// [`ControlError::Solver`] for non-finite values.
    pub fn reset(&mut self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> Result<(), ControlError> {
        self.solver.set_constant_guess(x, u)?;
        self.started = false;
        self.prepared = None;
        Ok(())
    }

    /// Starts a control step: warm-starts from the last step's solution
    /// (shifted by the control period), except right after
    /// [`Controller::reset`]. Returns the OCP for this step's references
    /// and parameters.
    ///
    /// # Errors
    /// [`ControlError::Solver`] when the model fails on the shifted first
    /// node; the iterate is unchanged then.
    pub fn begin_step(&mut self) -> Result<&mut Ocp<NX, NU, NP>, ControlError> {
        if self.started {
            self.solver.shift_with_prediction(self.settings.control_period)?;
        }
        self.started = true;
        self.prepared = None;
        Ok(self.solver.ocp_mut())
    }

    /// RTI preparation, before the measurement arrives (nothing in SQP
    /// mode). A failure is reported by the following
    /// [`Controller::feedback`], which then falls back.
    pub fn prepare(&mut self) -> Option<&SolveReport> {
        if self.settings.mode == Mode::Rti {
            self.prepared = Some(self.solver.prepare());
        }
        self.prepared.as_ref().and_then(|p| p.as_ref().ok())
    }

    /// Solves for the measured state `x0` (RTI feedback, or SQP to
    /// convergence) and returns the input to apply; see the type's docs for
    /// the fallback. In RTI mode without a [`Controller::prepare`] this
    /// step, it prepares first.
    pub fn feedback(&mut self, x0: &[f64]) -> Control<NU> {
        let (result, prepared) = match self.settings.mode {
            Mode::Rti => {
                let prepared = self.prepared.take().unwrap_or_else(|| self.solver.prepare());
                match prepared {
                    Ok(report) => (self.solver.feedback(x0), Some(report)),
                    Err(e) => (Err(e), None),
                }
            }
            Mode::Sqp => {
                (self.solver.ocp_mut().set_x0(x0).map_err(Into::into).and_then(|()| self.solver.solve()), None)
            }
        };
        let (u, saturated, source) = if result.is_ok() {
            let (u, saturated) = self.clipped(*self.solver.u0());
            (u, saturated, InputSource::Solution)
        } else {
            self.fallback()
        };
        Control { u, saturated, source, result, prepared }
    }

    /// The input of a failed step, as [`Controller::feedback`] applies it
    /// (see the type's docs), without solving: for a step the loop itself
    /// rejects, e.g. an implausible measurement. Returns the input, which
    /// entries are at a bound, and where it came from
    /// ([`InputSource::LastPlan`] or [`InputSource::SafeInput`]).
    #[must_use]
    pub fn fallback(&self) -> (SVector<f64, NU>, [bool; NU], InputSource) {
        let last = *self.solver.u0();
        let (u, source) = if last.iter().all(|v| v.is_finite()) {
            (last, InputSource::LastPlan)
        } else {
            (self.settings.safe_input, InputSource::SafeInput)
        };
        let (u, saturated) = self.clipped(u);
        (u, saturated, source)
    }

    /// `u` clipped to the input bounds of stage 0, and which entries are at a bound.
    fn clipped(&self, mut u: SVector<f64, NU>) -> (SVector<f64, NU>, [bool; NU]) {
        // Stage 0 exists: an OCP's horizon is at least 1 (Ocp::new).
        let (lower, upper) = self.solver.ocp().input_bounds(0);
        let saturated = clip_to_bounds(&mut u, lower, upper);
        (u, saturated)
    }

    /// The solver.
    #[must_use]
    pub fn solver(&self) -> &Solver<M, NX, NU, NP> {
        &self.solver
    }

    /// The solver, e.g. for settings or the OCP between steps.
    pub fn solver_mut(&mut self) -> &mut Solver<M, NX, NU, NP> {
        &mut self.solver
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &ControllerSettings<NU> {
        &self.settings
    }

    /// Gives the solver back.
    #[must_use]
    pub fn into_solver(self) -> Solver<M, NX, NU, NP> {
        self.solver
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_reports_saturation() {
        let mut u = SVector::<f64, 3>::new(-2.0, 0.5, 1.0);
        let sat = clip_to_bounds(&mut u, &SVector::from([-1.0; 3]), &SVector::from([1.0; 3]));
        assert_eq!(u, SVector::<f64, 3>::new(-1.0, 0.5, 1.0));
        assert_eq!(sat, [true, false, true]);
    }

    #[test]
    fn layouts_reject_unknown_and_duplicate_names() {
        assert!(matches!(
            References::new(&["a", "b"], &["a"], &["c"]),
            Err(ControlError::UnknownName { name, .. }) if name == "c"
        ));
        assert!(matches!(References::new(&["a", "a"], &[], &[]), Err(ControlError::DuplicateName { .. })));
        let mut refs = References::new(&["a", "b"], &["a"], &["a"]).unwrap();
        assert!(refs.set_constant("b", 2.0).is_ok());
        assert!(refs.set_constant("z", 2.0).is_err());
        assert!(refs.set_constant("b", f64::NAN).is_err());
    }
}
