//! The solver state that a solve depends on besides the OCP data and the
//! settings, to read and to restore: what makes a warm-started solve
//! repeatable bit for bit elsewhere (a flight recorder's replay, a test).
//!
//! A [`Solver::solve`](crate::sqp::Solver::solve), or an RTI step
//! ([`Solver::prepare`](crate::sqp::Solver::prepare) then
//! [`Solver::feedback`](crate::sqp::Solver::feedback)), is a function of
//! the OCP data, the settings and three things the solver carries from one
//! call to the next:
//!
//! - the primal iterate (the last solution, shifted: the initial guess);
//! - the SQP multipliers of that iterate (shifted with it), which the
//!   residuals, the convergence test and the exact Hessian read;
//! - the QP engine's warm start: the Riccati engine restarts from the last
//!   QP solution's multipliers and slacks ([`QpWarmStart::Riccati`]).
//!
//! [`Solver::warm_start_into`](crate::sqp::Solver::warm_start_into) copies
//! all three into a [`WarmStart`] (allocation-free once the buffer has the
//! solver's shapes); [`Solver::set_warm_start`](crate::sqp::Solver::set_warm_start)
//! restores them, after checking every length and value. A solver built
//! with the same OCP data, settings and engine settings and given the same
//! warm start then computes the same iterates, to the bit.
//!
//! Not part of it: the RTI preparation. Between `prepare` and `feedback`
//! the solver holds a linearisation and, with a hot-starting engine, the
//! speculative QP's factorisation; reading the state then is refused
//! ([`WarmStartError::Prepared`]). Read it before `prepare` and replay the
//! step as prepare then feedback. (The preparation's residuals use the
//! `x̂` the OCP holds when `prepare` runs, which is OCP data: give the OCP
//! that value before `prepare` to repeat them too.)

/// Everything a solve starts from besides the OCP data and the settings.
/// Rows are per stage; each field's docs give the shape for horizon `N`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WarmStart {
    /// States of the iterate: `N + 1` rows of `NX`.
    pub x: Vec<Vec<f64>>,
    /// Inputs of the iterate: `N` rows of `NU`.
    pub u: Vec<Vec<f64>>,
    /// The SQP multipliers of the iterate.
    pub multipliers: Multipliers,
    /// The QP engine's warm start.
    pub qp: QpWarmStart,
}

/// The SQP multipliers of an iterate, in the convention of
/// [`OcpQpSolution`](crate::qp::OcpQpSolution) (the dimensions are the QP's:
/// [`QpDims`](crate::qp::QpDims)).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Multipliers {
    /// Dynamics multipliers: `N` rows of `NX`.
    pub pi: Vec<Vec<f64>>,
    /// Input lower bounds: `N` rows of `NU`.
    pub lam_lbu: Vec<Vec<f64>>,
    /// Input upper bounds: `N` rows of `NU`.
    pub lam_ubu: Vec<Vec<f64>>,
    /// State lower bounds: `N + 1` rows of `idxbx.len()`.
    pub lam_lbx: Vec<Vec<f64>>,
    /// State upper bounds: as `lam_lbx`.
    pub lam_ubx: Vec<Vec<f64>>,
    /// General lower rows: `N + 1` rows of `ng` (`ng_e` at stage `N`).
    pub lam_lg: Vec<Vec<f64>>,
    /// General upper rows: as `lam_lg`.
    pub lam_ug: Vec<Vec<f64>>,
    /// Lower soft slacks: `N + 1` rows of the stage's soft count.
    pub lam_sl: Vec<Vec<f64>>,
    /// Upper soft slacks: as `lam_sl`.
    pub lam_su: Vec<Vec<f64>>,
}

/// What a QP engine carries into its next solve.
// One value per buffer, kept and reused: its size on the stack does not
// matter, and a box would only add an indirection to every access.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Default, PartialEq)]
pub enum QpWarmStart {
    /// Nothing: the next solve starts cold (no earlier solve, a failed
    /// one, warm start off, or an engine without a warm start). Restored,
    /// the engine's next solve is that of a new engine.
    #[default]
    Cold,
    /// The Riccati engine's last solution ([`crate::qp::riccati::RiccatiQp`]).
    Riccati(RiccatiWarmStart),
}

/// The Riccati engine's state after a successful solve, which its next
/// warm-started solve starts from. The engine's rows of stage `k` are its
/// input bounds (`k < N`, `NU` of them), its state bounds (`k > 0`,
/// `idxbx.len()`) and its general rows (`ng`, or `ng_e` at `k = N`), in
/// that order; every row vector below has one entry per row, `N + 1`
/// stages. Sides without a finite bound hold values the engine does not
/// read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RiccatiWarmStart {
    /// Dynamics multipliers: `N` rows of `NX`.
    pub pi: Vec<Vec<f64>>,
    /// Slacks of the lower sides.
    pub t_l: Vec<Vec<f64>>,
    /// Slacks of the upper sides.
    pub t_u: Vec<Vec<f64>>,
    /// Multipliers of the lower sides.
    pub lam_l: Vec<Vec<f64>>,
    /// Multipliers of the upper sides.
    pub lam_u: Vec<Vec<f64>>,
    /// Penalised slacks of soft lower sides (0 elsewhere).
    pub s_l: Vec<Vec<f64>>,
    /// Penalised slacks of soft upper sides.
    pub s_u: Vec<Vec<f64>>,
    /// Multipliers of `s_l >= 0`.
    pub nu_l: Vec<Vec<f64>>,
    /// Multipliers of `s_u >= 0`.
    pub nu_u: Vec<Vec<f64>>,
}

impl WarmStart {
    /// Whether every value is finite (a state that a file can hold and
    /// [`Solver::set_warm_start`](crate::sqp::Solver::set_warm_start) accepts).
    #[must_use]
    pub fn is_finite(&self) -> bool {
        let m = &self.multipliers;
        let mut all = vec_rows_finite(&self.x) && vec_rows_finite(&self.u);
        for rows in [&m.pi, &m.lam_lbu, &m.lam_ubu, &m.lam_lbx, &m.lam_ubx, &m.lam_lg, &m.lam_ug, &m.lam_sl, &m.lam_su]
        {
            all &= vec_rows_finite(rows);
        }
        if let QpWarmStart::Riccati(r) = &self.qp {
            for rows in r.fields() {
                all &= vec_rows_finite(rows.1);
            }
        }
        all
    }
}

impl RiccatiWarmStart {
    /// The per-row fields with their names, in a fixed order.
    pub(crate) fn fields(&self) -> [(&'static str, &Vec<Vec<f64>>); 8] {
        [
            ("t_l", &self.t_l),
            ("t_u", &self.t_u),
            ("lam_l", &self.lam_l),
            ("lam_u", &self.lam_u),
            ("s_l", &self.s_l),
            ("s_u", &self.s_u),
            ("nu_l", &self.nu_l),
            ("nu_u", &self.nu_u),
        ]
    }
}

fn vec_rows_finite(rows: &[Vec<f64>]) -> bool {
    rows.iter().all(|r| r.iter().all(|v| v.is_finite()))
}

/// Why a warm start could not be read or restored. The solver is unchanged
/// and usable after each of them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum WarmStartError {
    /// A field has the wrong number of rows, or a row the wrong length.
    #[error("warm start `{what}`{}: has {got} entries, expected {expected}", stage.map(|k| format!(" at stage {k}")).unwrap_or_default())]
    Dimension {
        /// The field.
        what: &'static str,
        /// The stage of a row (`None`: the number of rows).
        stage: Option<usize>,
        /// Required.
        expected: usize,
        /// Given.
        got: usize,
    },
    /// A value is NaN or infinite.
    #[error("warm start `{what}` at stage {stage}, entry {index}: {value} is not finite")]
    NonFinite {
        /// The field.
        what: &'static str,
        /// Its stage.
        stage: usize,
        /// The entry.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The QP engine cannot export its state, or the warm start is one of
    /// another engine.
    #[error("QP engine `{engine}`: {reason}")]
    Engine {
        /// The engine's name.
        engine: &'static str,
        /// Why.
        reason: String,
    },
    /// Read between `prepare` and `feedback`: the state then includes the
    /// preparation, which is not part of a warm start (read it before
    /// `prepare`).
    #[error("the solver is prepared (between prepare and feedback): read the warm start before prepare")]
    Prepared,
}

/// Copies `src` into `dst` row by row, reusing `dst`'s memory: allocates
/// only where `dst` has fewer rows or a row less capacity than needed.
pub(crate) fn copy_rows<'a>(dst: &mut Vec<Vec<f64>>, src: impl ExactSizeIterator<Item = &'a [f64]>) {
    let len = src.len();
    dst.truncate(len);
    while dst.len() < len {
        dst.push(Vec::new());
    }
    for (d, s) in dst.iter_mut().zip(src) {
        d.clear();
        d.extend_from_slice(s);
    }
}

/// Checks that `rows` has `count` rows, row `k` of length `len(k)`, every
/// value finite.
pub(crate) fn check_rows(
    what: &'static str,
    rows: &[Vec<f64>],
    count: usize,
    len: impl Fn(usize) -> usize,
) -> Result<(), WarmStartError> {
    if rows.len() != count {
        return Err(WarmStartError::Dimension { what, stage: None, expected: count, got: rows.len() });
    }
    for (k, row) in rows.iter().enumerate() {
        if row.len() != len(k) {
            return Err(WarmStartError::Dimension { what, stage: Some(k), expected: len(k), got: row.len() });
        }
        if let Some((index, &value)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(WarmStartError::NonFinite { what, stage: k, index, value });
        }
    }
    Ok(())
}
