//! The OCP-structured quadratic program of one SQP iteration, and its engines.
//!
//! Notation follows HPIPM's guide. For stages `k = 0..N-1`:
//!
//! ```text
//! min  sum_k ½ [x;u]' [Q S'; S R] [x;u] + q'x + r'u   +  ½ x_N' Q_N x_N + q_N' x_N
//! s.t. x_{k+1} = A_k x_k + B_k u_k + b_k
//!      x_0 = x0
//!      lbu_k <= u_k <= ubu_k
//!      lbx_k <= x_k[idxbx] <= ubx_k            (k = 1..N)
//!      lg_k <= C_k x_k + D_k u_k <= ug_k        (k = 0..N-1)
//!      lg_N <= C_N x_N <= ug_N                  (terminal rows)
//! ```
//!
//! Infinite bounds mean "no bound". Multipliers follow the same convention
//! in every engine: `pi_k` belongs to the dynamics of stage k, the
//! stationarity in `x_{k+1}` reads `... - pi_k + A_{k+1}' pi_{k+1} = 0`, and
//! bound multipliers are non-negative, `lam_ub*` pushing down, `lam_lb*` up.
//!
//! ## Soft rows
//!
//! Rows named in [`QpDims::soft`] are soft, in HPIPM's formulation: each
//! finite side gets its own slack, `lb - s_l <= row`, `row <= ub + s_u`,
//! `s_l, s_u >= 0`, and the cost gains `zl' s_l + ½ s_l' diag(Zl) s_l` (and
//! the same for `s_u`). The penalties of stage k are stacked in the order
//! of [`QpDims::soft_rows`]: soft inputs (k < N), soft state bounds
//! (k > 0), soft general rows (the stage's or the terminal ones). An L1
//! penalty above the largest multiplier the hard problem would need makes
//! the soft row exact (the slack stays 0 whenever the hard problem is
//! feasible).
#![allow(non_snake_case)]

#[cfg(feature = "clarabel")]
pub mod clarabel;
pub mod riccati;

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::model::{largest_magnitude, within_magnitude};
use crate::warm_start::{QpWarmStart, WarmStartError};

/// The largest magnitude of QP data the engines accept: every finite
/// bound, and the sum of `|entry|` over each data block (a stage's
/// dynamics, its cost, x0), so that products of two stay far from overflow.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// Dimensions of an OCP-structured QP that fix its memory.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct QpDims {
    /// Horizon N (number of stages with inputs).
    pub n: usize,
    /// Indices of the state components with box bounds (stages 1..N).
    pub idxbx: Vec<usize>,
    /// Number of general constraints per stage (stages 0..N-1).
    pub ng: usize,
    /// Number of terminal general constraints `C_N x_N` (stage N).
    pub ng_e: usize,
    /// Which rows are soft (the same at every stage where the row exists).
    pub soft: SoftRows,
}

/// The soft rows of a QP; see the module docs for the formulation.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SoftRows {
    /// Input components `j` whose bounds are soft (stages 0..N-1).
    pub input: Vec<usize>,
    /// Positions `b` in [`QpDims::idxbx`] whose bounds are soft (stages 1..N).
    pub state: Vec<usize>,
    /// General rows `g` that are soft (stages 0..N-1).
    pub general: Vec<usize>,
    /// Terminal general rows that are soft (stage N).
    pub general_e: Vec<usize>,
}

impl SoftRows {
    /// The soft rows of stage `k` of a horizon `n`, in the order of the
    /// stage's penalty and slack vectors: soft inputs (k < N), soft state
    /// bounds (k > 0), soft general rows (the terminal ones at k = N).
    pub fn at_stage(&self, k: usize, n: usize) -> impl Iterator<Item = SoftRow> + '_ {
        let (path, after_start) = (k < n, k > 0);
        let input = self.input.iter().filter(move |_| path).map(|&j| SoftRow::Input(j));
        let state = self.state.iter().filter(move |_| after_start).map(|&b| SoftRow::State(b));
        let general = if path { &self.general } else { &self.general_e };
        input.chain(state).chain(general.iter().map(|&g| SoftRow::General(g)))
    }
}

/// Which kind of row a soft row of a stage is, and its index in its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SoftRow {
    /// The bound of input `j`.
    Input(usize),
    /// State bound number `b` (the state `idxbx[b]`).
    State(usize),
    /// General row `g` (of the stage, or of the terminal rows at stage N).
    General(usize),
}

impl QpDims {
    /// Dimensions without general or soft rows.
    #[must_use]
    pub fn new(n: usize, idxbx: Vec<usize>) -> Self {
        Self { n, idxbx, ..Self::default() }
    }

    /// Number of general rows of stage `k` (`ng`, or `ng_e` at `k = N`).
    #[must_use]
    pub fn general_rows(&self, k: usize) -> usize {
        if k < self.n { self.ng } else { self.ng_e }
    }

    /// The soft rows of stage `k`, in the order of its penalty and slack
    /// vectors: soft inputs (k < N), soft state bounds (k > 0), soft
    /// general rows.
    pub fn soft_rows(&self, k: usize) -> impl Iterator<Item = SoftRow> + '_ {
        self.soft.at_stage(k, self.n)
    }

    /// Whether any row is soft.
    #[must_use]
    pub fn has_soft_rows(&self) -> bool {
        let s = &self.soft;
        !(s.input.is_empty() && s.state.is_empty() && s.general.is_empty() && s.general_e.is_empty())
    }

    /// Number of soft rows of stage `k`.
    #[must_use]
    pub fn soft_count(&self, k: usize) -> usize {
        let (path, after_start) = (k < self.n, k > 0);
        let general = if path { self.soft.general.len() } else { self.soft.general_e.len() };
        usize::from(path) * self.soft.input.len() + usize::from(after_start) * self.soft.state.len() + general
    }

    /// Checks that every index names an existing row, none twice, for
    /// `nx` states and `nu` inputs.
    ///
    /// # Errors
    /// [`QpError::Setup`] naming the list and the index.
    pub fn validate(&self, nx: usize, nu: usize) -> Result<(), QpError> {
        let lists = [
            ("idxbx", &self.idxbx, nx),
            ("soft.input", &self.soft.input, nu),
            ("soft.state", &self.soft.state, self.idxbx.len()),
            ("soft.general", &self.soft.general, self.ng),
            ("soft.general_e", &self.soft.general_e, self.ng_e),
        ];
        for (name, list, len) in lists {
            for (i, &r) in list.iter().enumerate() {
                if r >= len {
                    return Err(QpError::Setup(format!("QP `{name}` holds {r}, but there are only {len} such rows")));
                }
                if list[..i].contains(&r) {
                    return Err(QpError::Setup(format!("QP `{name}` holds {r} twice")));
                }
            }
        }
        Ok(())
    }
}

/// The data of one structured QP; all vectors are allocated at construction.
#[derive(Debug, Clone)]
pub struct OcpQp<const NX: usize, const NU: usize> {
    /// Dimensions.
    pub dims: QpDims,
    /// Dynamics `A_k`, k = 0..N-1.
    pub A: Vec<SMatrix<f64, NX, NX>>,
    /// Dynamics `B_k`.
    pub B: Vec<SMatrix<f64, NX, NU>>,
    /// Dynamics offset `b_k`.
    pub b: Vec<SVector<f64, NX>>,
    /// State Hessian blocks, k = 0..N.
    pub Q: Vec<SMatrix<f64, NX, NX>>,
    /// Cross blocks `S_k` (NU × NX), k = 0..N-1.
    pub S: Vec<SMatrix<f64, NU, NX>>,
    /// Input Hessian blocks, k = 0..N-1.
    pub R: Vec<SMatrix<f64, NU, NU>>,
    /// State gradients, k = 0..N.
    pub q: Vec<SVector<f64, NX>>,
    /// Input gradients, k = 0..N-1.
    pub r: Vec<SVector<f64, NU>>,
    /// Fixed initial state.
    pub x0: SVector<f64, NX>,
    /// Input lower bounds, k = 0..N-1.
    pub lbu: Vec<SVector<f64, NU>>,
    /// Input upper bounds.
    pub ubu: Vec<SVector<f64, NU>>,
    /// State lower bounds on `idxbx`, k = 0..N (stage 0 unused: x0 is fixed).
    pub lbx: Vec<DVector<f64>>,
    /// State upper bounds on `idxbx`.
    pub ubx: Vec<DVector<f64>>,
    /// General constraint matrices on states, k = 0..N: `ng × NX`, and
    /// `ng_e × NX` at k = N.
    pub C: Vec<DMatrix<f64>>,
    /// General constraint matrices on inputs (`ng × NU`), k = 0..N-1.
    pub D: Vec<DMatrix<f64>>,
    /// General lower bounds, k = 0..N (length `ng`, `ng_e` at k = N).
    pub lg: Vec<DVector<f64>>,
    /// General upper bounds.
    pub ug: Vec<DVector<f64>>,
    /// L2 penalties of the lower slacks, k = 0..N, in the order of
    /// [`QpDims::soft_rows`] (length [`QpDims::soft_count`]).
    pub Zl: Vec<DVector<f64>>,
    /// L2 penalties of the upper slacks.
    pub Zu: Vec<DVector<f64>>,
    /// L1 penalties of the lower slacks.
    pub zl: Vec<DVector<f64>>,
    /// L1 penalties of the upper slacks.
    pub zu: Vec<DVector<f64>>,
}

impl<const NX: usize, const NU: usize> OcpQp<NX, NU> {
    /// A QP of the given dimensions with zero data and no bounds.
    #[must_use]
    pub fn new(dims: QpDims) -> Self {
        let (n, nbx, ng) = (dims.n, dims.idxbx.len(), dims.ng);
        let inf = f64::INFINITY;
        let per_stage = |len: &dyn Fn(usize) -> usize, value: f64| -> Vec<DVector<f64>> {
            (0..=n).map(|k| DVector::from_element(len(k), value)).collect()
        };
        let general = |k: usize| dims.general_rows(k);
        let soft = |k: usize| dims.soft_count(k);
        Self {
            A: vec![SMatrix::zeros(); n],
            B: vec![SMatrix::zeros(); n],
            b: vec![SVector::zeros(); n],
            Q: vec![SMatrix::zeros(); n + 1],
            S: vec![SMatrix::zeros(); n],
            R: vec![SMatrix::zeros(); n],
            q: vec![SVector::zeros(); n + 1],
            r: vec![SVector::zeros(); n],
            x0: SVector::zeros(),
            lbu: vec![SVector::repeat(-inf); n],
            ubu: vec![SVector::repeat(inf); n],
            lbx: vec![DVector::from_element(nbx, -inf); n + 1],
            ubx: vec![DVector::from_element(nbx, inf); n + 1],
            C: (0..=n).map(|k| DMatrix::zeros(general(k), NX)).collect(),
            D: vec![DMatrix::zeros(ng, NU); n],
            lg: per_stage(&general, -inf),
            ug: per_stage(&general, inf),
            Zl: per_stage(&soft, 0.0),
            Zu: per_stage(&soft, 0.0),
            zl: per_stage(&soft, 0.0),
            zu: per_stage(&soft, 0.0),
            dims,
        }
    }

    /// Horizon N.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.dims.n
    }

    /// The value of a soft row of stage `k` at `(x, u)` and its bounds
    /// (`u` is `None` at the terminal stage). Shapes must have been checked.
    fn soft_row(&self, k: usize, row: SoftRow, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> (f64, f64, f64) {
        let value = match row {
            SoftRow::Input(j) => u.map_or(0.0, |u| u[j]),
            SoftRow::State(b) => x[self.dims.idxbx[b]],
            SoftRow::General(g) => {
                // Plain loops: a transposed row view would allocate.
                let mut v: f64 = (0..NX).map(|j| self.C[k][(g, j)] * x[j]).sum();
                if let (Some(d), Some(u)) = (self.D.get(k), u) {
                    v += (0..NU).map(|j| d[(g, j)] * u[j]).sum::<f64>();
                }
                v
            }
        };
        let (lb, ub) = self.soft_bounds(k, row);
        (value, lb, ub)
    }

    /// The bounds of a soft row of stage `k`. Shapes must have been checked.
    pub(crate) fn soft_bounds(&self, k: usize, row: SoftRow) -> (f64, f64) {
        match row {
            SoftRow::Input(j) => (self.lbu[k][j], self.ubu[k][j]),
            SoftRow::State(b) => (self.lbx[k][b], self.ubx[k][b]),
            SoftRow::General(g) => (self.lg[k][g], self.ug[k][g]),
        }
    }

    /// Checks the values an engine needs before it starts: every data block
    /// (a stage's dynamics, its cost, the terminal cost with x0, the general
    /// constraint matrices, the slack penalties) finite and within
    /// [`MAX_MAGNITUDE`], every bound not NaN and, where finite, within it
    /// (infinite means none), every slack penalty non-negative. Both engines
    /// run it on each cold solve.
    ///
    /// # Errors
    /// [`QpError::Numerical`] for non-finite data or a NaN bound,
    /// [`QpError::BadlyScaled`] beyond the limit, naming the block and stage;
    /// [`QpError::Setup`] for a negative penalty.
    #[inline(always)]
    pub fn check_values(&self) -> Result<(), QpError> {
        let n = self.horizon();
        let data = |what: &str, k: usize, parts: &[&[f64]]| check_block(what, Some(k), parts);
        // Bounds: infinite means none; NaN or a huge finite value is an error.
        let bounds = |what: &str, k: usize, values: &mut dyn Iterator<Item = &f64>| -> Result<(), QpError> {
            for &v in values {
                if v.is_nan() {
                    return Err(QpError::Numerical(format!("NaN {what} at stage {k}")));
                }
                if v.is_finite() && v.abs() > MAX_MAGNITUDE {
                    return Err(QpError::BadlyScaled {
                        what: format!("{what} at stage {k}"),
                        magnitude: v.abs(),
                        limit: MAX_MAGNITUDE,
                    });
                }
            }
            Ok(())
        };
        for k in 0..n {
            data("A, B or b", k, &[self.A[k].as_slice(), self.B[k].as_slice(), self.b[k].as_slice()])?;
            let cost = [
                self.Q[k].as_slice(),
                self.S[k].as_slice(),
                self.R[k].as_slice(),
                self.q[k].as_slice(),
                self.r[k].as_slice(),
            ];
            data("cost data", k, &cost)?;
            bounds("input bound", k, &mut self.lbu[k].iter().chain(self.ubu[k].iter()))?;
            if self.dims.ng > 0 {
                data("general constraint matrices", k, &[self.C[k].as_slice(), self.D[k].as_slice()])?;
            }
        }
        data("terminal cost or x0", n, &[self.Q[n].as_slice(), self.q[n].as_slice(), self.x0.as_slice()])?;
        if self.dims.ng_e > 0 {
            data("terminal constraint matrix", n, &[self.C[n].as_slice()])?;
        }
        for k in 0..=n {
            bounds("state bound", k, &mut self.lbx[k].iter().chain(self.ubx[k].iter()))?;
            bounds("general bound", k, &mut self.lg[k].iter().chain(self.ug[k].iter()))?;
            if self.Zl[k].is_empty() {
                continue;
            }
            let penalties =
                [self.Zl[k].as_slice(), self.Zu[k].as_slice(), self.zl[k].as_slice(), self.zu[k].as_slice()];
            data("slack penalties", k, &penalties)?;
            if penalties.iter().any(|p| p.iter().any(|&v| v < 0.0)) {
                return Err(QpError::Setup(format!(
                    "a slack penalty at stage {k} is negative; penalties must be >= 0"
                )));
            }
        }
        Ok(())
    }

    /// Checks that every public vector has the length and every row the size
    /// that [`OcpQp::dims`] implies (the fields are public, so a caller can
    /// break them); engines call it before touching the data.
    ///
    /// # Errors
    /// [`QpError::Setup`] naming the first field that disagrees.
    pub fn check_shapes(&self) -> Result<(), QpError> {
        self.dims.validate(NX, NU)?;
        let (n, nbx, ng) = (self.dims.n, self.dims.idxbx.len(), self.dims.ng);
        let counts = [
            ("A", self.A.len(), n),
            ("B", self.B.len(), n),
            ("b", self.b.len(), n),
            ("Q", self.Q.len(), n + 1),
            ("S", self.S.len(), n),
            ("R", self.R.len(), n),
            ("q", self.q.len(), n + 1),
            ("r", self.r.len(), n),
            ("lbu", self.lbu.len(), n),
            ("ubu", self.ubu.len(), n),
            ("lbx", self.lbx.len(), n + 1),
            ("ubx", self.ubx.len(), n + 1),
            ("lg", self.lg.len(), n + 1),
            ("ug", self.ug.len(), n + 1),
            ("C", self.C.len(), n + 1),
            ("D", self.D.len(), n),
            ("Zl", self.Zl.len(), n + 1),
            ("Zu", self.Zu.len(), n + 1),
            ("zl", self.zl.len(), n + 1),
            ("zu", self.zu.len(), n + 1),
        ];
        check_counts("QP", &counts)?;
        let general = |k: usize| self.dims.general_rows(k);
        let soft = |k: usize| self.dims.soft_count(k);
        for (k, c) in self.C.iter().enumerate() {
            if c.shape() != (general(k), NX) {
                return Err(QpError::Setup(format!(
                    "QP `C` at stage {k} is {}×{}, its dimensions need {}×{NX}",
                    c.nrows(),
                    c.ncols(),
                    general(k)
                )));
            }
        }
        if let Some(k) = self.D.iter().position(|d| d.shape() != (ng, NU)) {
            return Err(QpError::Setup(format!(
                "QP `D` at stage {k} is {}×{}, its dimensions need {ng}×{NU}",
                self.D[k].nrows(),
                self.D[k].ncols()
            )));
        }
        check_rows("QP", "lbx", &self.lbx, &|_| nbx)?;
        check_rows("QP", "ubx", &self.ubx, &|_| nbx)?;
        check_rows("QP", "lg", &self.lg, &general)?;
        check_rows("QP", "ug", &self.ug, &general)?;
        // Penalties are read only through the soft rows.
        if self.dims.has_soft_rows() {
            for (field, rows) in [("Zl", &self.Zl), ("Zu", &self.Zu), ("zl", &self.zl), ("zu", &self.zu)] {
                check_rows("QP", field, rows, &soft)?;
            }
        }
        Ok(())
    }
}

/// One data block (e.g. a stage's cost) must be finite and within
/// [`MAX_MAGNITUDE`]: one vectorised pass, the exact culprit looked for only
/// when it fails. Used by [`OcpQp::check_values`] and by the hot start's
/// check of a new x0.
/// Inlined, so that the pass compiles with the caller's vector width (the
/// Riccati engine's AVX2 build); the message is built out of line.
#[inline(always)]
pub(crate) fn check_block(what: &str, stage: Option<usize>, parts: &[&[f64]]) -> Result<(), QpError> {
    if parts.iter().all(|p| within_magnitude(p, MAX_MAGNITUDE)) {
        return Ok(());
    }
    Err(block_error(what, stage, parts))
}

/// What is wrong with a block that [`check_block`] refused.
#[cold]
#[inline(never)]
fn block_error(what: &str, stage: Option<usize>, parts: &[&[f64]]) -> QpError {
    let at = stage.map(|k| format!(" at stage {k}")).unwrap_or_default();
    let magnitude = parts
        .iter()
        .map(|p| largest_magnitude(p))
        .fold(0.0f64, |a, m| if m.is_nan() || a.is_nan() { f64::NAN } else { a.max(m) });
    if magnitude.is_nan() {
        QpError::Numerical(format!("non-finite {what}{at}"))
    } else {
        // Every entry may be in range while their sum is not: the block as
        // a whole is beyond what the arithmetic can carry.
        QpError::BadlyScaled { what: format!("{what}{at}"), magnitude, limit: MAX_MAGNITUDE }
    }
}

/// `(field, found, expected)` counts must agree.
fn check_counts(what: &str, counts: &[(&str, usize, usize)]) -> Result<(), QpError> {
    match counts.iter().find(|(_, found, expected)| found != expected) {
        None => Ok(()),
        Some((field, found, expected)) => {
            Err(QpError::Setup(format!("{what} `{field}` has {found} entries, its dimensions need {expected}")))
        }
    }
}

/// Every vector `rows[k]` has length `len(k)`.
fn check_rows(what: &str, field: &str, rows: &[DVector<f64>], len: &impl Fn(usize) -> usize) -> Result<(), QpError> {
    match rows.iter().enumerate().find(|(k, v)| v.len() != len(*k)) {
        None => Ok(()),
        Some((k, v)) => Err(QpError::Setup(format!(
            "{what} `{field}` at stage {k} has {} entries, its dimensions need {}",
            v.len(),
            len(k)
        ))),
    }
}

/// A primal-dual solution of an [`OcpQp`].
#[derive(Debug, Clone)]
pub struct OcpQpSolution<const NX: usize, const NU: usize> {
    /// States, k = 0..N.
    pub x: Vec<SVector<f64, NX>>,
    /// Inputs, k = 0..N-1.
    pub u: Vec<SVector<f64, NU>>,
    /// Dynamics multipliers, k = 0..N-1.
    pub pi: Vec<SVector<f64, NX>>,
    /// Input lower-bound multipliers.
    pub lam_lbu: Vec<SVector<f64, NU>>,
    /// Input upper-bound multipliers.
    pub lam_ubu: Vec<SVector<f64, NU>>,
    /// State lower-bound multipliers, k = 0..N.
    pub lam_lbx: Vec<DVector<f64>>,
    /// State upper-bound multipliers.
    pub lam_ubx: Vec<DVector<f64>>,
    /// General lower multipliers, k = 0..N.
    pub lam_lg: Vec<DVector<f64>>,
    /// General upper multipliers.
    pub lam_ug: Vec<DVector<f64>>,
    /// Lower slacks of the soft rows, k = 0..N, in the order of
    /// [`QpDims::soft_rows`]: the violation `max(0, lb − row)` at the
    /// solution (for fixed states and inputs the exact minimiser of the
    /// slack's penalty), 0 where the side has no finite bound.
    pub sl: Vec<DVector<f64>>,
    /// Upper slacks.
    pub su: Vec<DVector<f64>>,
    /// Multipliers of `sl >= 0`.
    pub lam_sl: Vec<DVector<f64>>,
    /// Multipliers of `su >= 0`.
    pub lam_su: Vec<DVector<f64>>,
}

impl<const NX: usize, const NU: usize> OcpQpSolution<NX, NU> {
    /// Checks that every vector has the length `dims` implies.
    ///
    /// # Errors
    /// [`QpError::Setup`] naming the first field that disagrees.
    pub fn check_shapes(&self, dims: &QpDims) -> Result<(), QpError> {
        let (n, nbx) = (dims.n, dims.idxbx.len());
        let counts = [
            ("x", self.x.len(), n + 1),
            ("u", self.u.len(), n),
            ("pi", self.pi.len(), n),
            ("lam_lbu", self.lam_lbu.len(), n),
            ("lam_ubu", self.lam_ubu.len(), n),
            ("lam_lbx", self.lam_lbx.len(), n + 1),
            ("lam_ubx", self.lam_ubx.len(), n + 1),
            ("lam_lg", self.lam_lg.len(), n + 1),
            ("lam_ug", self.lam_ug.len(), n + 1),
            ("sl", self.sl.len(), n + 1),
            ("su", self.su.len(), n + 1),
            ("lam_sl", self.lam_sl.len(), n + 1),
            ("lam_su", self.lam_su.len(), n + 1),
        ];
        check_counts("solution", &counts)?;
        let general = |k: usize| dims.general_rows(k);
        let soft = |k: usize| dims.soft_count(k);
        check_rows("solution", "lam_lbx", &self.lam_lbx, &|_| nbx)?;
        check_rows("solution", "lam_ubx", &self.lam_ubx, &|_| nbx)?;
        check_rows("solution", "lam_lg", &self.lam_lg, &general)?;
        check_rows("solution", "lam_ug", &self.lam_ug, &general)?;
        // Slacks are written only through the soft rows.
        if dims.has_soft_rows() {
            for (field, rows) in
                [("sl", &self.sl), ("su", &self.su), ("lam_sl", &self.lam_sl), ("lam_su", &self.lam_su)]
            {
                check_rows("solution", field, rows, &soft)?;
            }
        }
        Ok(())
    }

    /// Sets the slacks to the violations of the soft rows at the solution's
    /// states and inputs. An interior-point method carries a barrier offset
    /// in its slacks: a degenerate zero slack (an L2-only penalty on an
    /// inactive row) is only as small as the square root of the final
    /// complementarity, while the violation is exact.
    /// Their multipliers follow from the slacks' stationarity,
    /// `ν = z + Z s − λ` (at least 0).
    pub(crate) fn set_exact_slacks(&mut self, qp: &OcpQp<NX, NU>) {
        if !qp.dims.has_soft_rows() {
            return;
        }
        for k in 0..=qp.horizon() {
            for (i, row) in qp.dims.soft_rows(k).enumerate() {
                let (v, lb, ub) = qp.soft_row(k, row, &self.x[k], self.u.get(k));
                let (lam_l, lam_u) = self.row_multipliers(k, row);
                let (sl, su) = (
                    if lb.is_finite() { (lb - v).max(0.0) } else { 0.0 },
                    if ub.is_finite() { (v - ub).max(0.0) } else { 0.0 },
                );
                self.sl[k][i] = sl;
                self.su[k][i] = su;
                self.lam_sl[k][i] =
                    if lb.is_finite() { (qp.zl[k][i] + qp.Zl[k][i] * sl - lam_l).max(0.0) } else { 0.0 };
                self.lam_su[k][i] =
                    if ub.is_finite() { (qp.zu[k][i] + qp.Zu[k][i] * su - lam_u).max(0.0) } else { 0.0 };
            }
        }
    }

    /// The lower and upper multipliers of a soft row of stage `k`.
    pub(crate) fn row_multipliers(&self, k: usize, row: SoftRow) -> (f64, f64) {
        match row {
            SoftRow::Input(j) => (self.lam_lbu[k][j], self.lam_ubu[k][j]),
            SoftRow::State(b) => (self.lam_lbx[k][b], self.lam_ubx[k][b]),
            SoftRow::General(g) => (self.lam_lg[k][g], self.lam_ug[k][g]),
        }
    }

    /// The largest slack of any soft row (0 without soft rows).
    #[must_use]
    pub fn max_slack(&self) -> f64 {
        self.sl.iter().chain(&self.su).flat_map(|v| v.iter()).fold(0.0, |m, &s| m.max(s))
    }

    /// A zero solution for QPs of dimensions `dims`.
    #[must_use]
    pub fn new(dims: &QpDims) -> Self {
        let (n, nbx) = (dims.n, dims.idxbx.len());
        let per_stage =
            |len: &dyn Fn(usize) -> usize| -> Vec<DVector<f64>> { (0..=n).map(|k| DVector::zeros(len(k))).collect() };
        let general = |k: usize| dims.general_rows(k);
        let soft = |k: usize| dims.soft_count(k);
        Self {
            x: vec![SVector::zeros(); n + 1],
            u: vec![SVector::zeros(); n],
            pi: vec![SVector::zeros(); n],
            lam_lbu: vec![SVector::zeros(); n],
            lam_ubu: vec![SVector::zeros(); n],
            lam_lbx: vec![DVector::zeros(nbx); n + 1],
            lam_ubx: vec![DVector::zeros(nbx); n + 1],
            lam_lg: per_stage(&general),
            lam_ug: per_stage(&general),
            sl: per_stage(&soft),
            su: per_stage(&soft),
            lam_sl: per_stage(&soft),
            lam_su: per_stage(&soft),
        }
    }
}

/// What a QP engine reports about one solve.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct QpStats {
    /// Interior-point iterations.
    pub iterations: usize,
    /// Factorisations of the Newton system (one per iteration, except
    /// where a hot start reuses one).
    pub factorizations: usize,
    /// Whether the engine had to rebuild its internal factorisation
    /// structure (e.g. the set of finite bounds changed).
    pub rebuilt: bool,
}

/// Why a QP solve failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QpError {
    /// The QP has no feasible point.
    #[error("the QP is primal infeasible (constraints contradict each other or the dynamics)")]
    Infeasible,
    /// The QP is unbounded below (or its dual is infeasible).
    #[error("the QP is dual infeasible (unbounded objective; is the Hessian positive semidefinite?)")]
    Unbounded,
    /// The iteration limit was reached.
    #[error("the QP did not converge within {0} iterations")]
    MaxIterations(usize),
    /// An entry is so large that the interior-point arithmetic would
    /// overflow (products of two such entries are not representable):
    /// rescale the problem; use infinite bounds for "no bound".
    #[error(
        "QP data is badly scaled: {what} holds {magnitude:e}, above {limit:e}; rescale the problem (units, weights) or use infinite bounds for no bound"
    )]
    BadlyScaled {
        /// Which data (field and stage).
        what: String,
        /// The largest magnitude found.
        magnitude: f64,
        /// [`MAX_MAGNITUDE`].
        limit: f64,
    },
    /// The Hessian reduced to the dynamics is not positive definite: the
    /// factorisation of `R + B'PB` failed at a stage (an indefinite exact
    /// Hessian, or an `R` that is not positive definite).
    #[error("the QP is not convex: R + B'PB is not positive definite at stage {stage} (is R positive definite?)")]
    NotConvex {
        /// The stage whose factorisation failed.
        stage: usize,
    },
    /// Non-finite data entered the QP, or a numerical failure occurred.
    #[error("numerical failure in the QP engine: {0}")]
    Numerical(String),
    /// The engine could not be set up for this QP.
    #[error("QP engine setup failed: {0}")]
    Setup(String),
}

/// An engine that solves [`OcpQp`]s of fixed dimensions.
pub trait QpSolver<const NX: usize, const NU: usize>: Send {
    /// A short name for reports (`"clarabel"`, `"riccati"`).
    fn name(&self) -> &'static str;

    /// Solves `qp` into `solution`.
    ///
    /// # Errors
    /// A [`QpError`] when no solution was found; `solution` is then
    /// unspecified and the engine stays usable for the next call.
    fn solve(&mut self, qp: &OcpQp<NX, NU>, solution: &mut OcpQpSolution<NX, NU>) -> Result<QpStats, QpError>;

    /// How many times the engine built its internal solver from scratch.
    fn setups(&self) -> usize;

    /// Whether every stage block `[Q S'; S R]` must be positive
    /// semidefinite. An engine that returns `false` checks convexity itself
    /// where it matters, on the Hessian reduced to the dynamics (a Riccati
    /// recursion does, in `R + B'PB`), and fails with
    /// [`QpError::NotConvex`] when it is not convex; the SQP then
    /// convexifies the blocks and solves again.
    fn needs_convex_stages(&self) -> bool {
        true
    }

    /// Whether the engine can restart from its last primal-dual point
    /// ([`QpSolver::hot_start_next`]).
    fn supports_hot_start(&self) -> bool {
        false
    }

    /// Hint: the next [`QpSolver::solve`] gets the same QP as the last one
    /// except for `x0` (RTI: a speculative solve in the preparation phase,
    /// then the feedback solve with the measured state). Any QP is still
    /// solved to tolerance; the hint only chooses the starting point.
    fn hot_start_next(&mut self) {}

    /// Withdraws a [`QpSolver::hot_start_next`] hint: the next QP may differ
    /// in more than `x0`.
    fn cancel_hot_start(&mut self) {}

    /// Copies the state the next [`QpSolver::solve`] starts from into `out`
    /// ([`crate::warm_start`]), reusing its memory. A pending hot start is
    /// not part of it.
    ///
    /// # Errors
    /// [`WarmStartError::Engine`] when the engine keeps state it cannot
    /// export (the default, for engines that do not implement it).
    fn warm_start_into(&self, out: &mut QpWarmStart) -> Result<(), WarmStartError> {
        let _ = out;
        Err(WarmStartError::Engine { engine: self.name(), reason: "does not export its warm start".into() })
    }

    /// Restores a state read by [`QpSolver::warm_start_into`]; withdraws a
    /// pending hot start.
    ///
    /// # Errors
    /// [`WarmStartError`] for a state of another engine, wrong dimensions or
    /// non-finite values; the engine is unchanged then.
    fn set_warm_start(&mut self, warm: &QpWarmStart) -> Result<(), WarmStartError> {
        let _ = warm;
        Err(WarmStartError::Engine { engine: self.name(), reason: "does not restore a warm start".into() })
    }
}
