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
//!      lg_k <= C x_k + D u_k <= ug_k            (k = 0..N-1)
//! ```
//!
//! Infinite bounds mean "no bound". Multipliers follow the same convention
//! in every engine: `pi_k` belongs to the dynamics of stage k, the
//! stationarity in `x_{k+1}` reads `... - pi_k + A_{k+1}' pi_{k+1} = 0`, and
//! bound multipliers are non-negative, `lam_ub*` pushing down, `lam_lb*` up.
#![allow(non_snake_case)]

#[cfg(feature = "clarabel")]
pub mod clarabel;
pub mod riccati;

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::model::{largest_magnitude, within_magnitude};

/// The largest magnitude of QP data the engines accept: every finite
/// bound, and the sum of `|entry|` over each data block (a stage's
/// dynamics, its cost, x0), so that products of two stay far from overflow.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// Dimensions of an OCP-structured QP that fix its memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QpDims {
    /// Horizon N (number of stages with inputs).
    pub n: usize,
    /// Indices of the state components with box bounds (stages 1..N).
    pub idxbx: Vec<usize>,
    /// Number of general constraints per stage (stages 0..N-1).
    pub ng: usize,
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
    /// General constraint matrix on states (ng × NX), the same for all stages.
    pub C: DMatrix<f64>,
    /// General constraint matrix on inputs (ng × NU).
    pub D: DMatrix<f64>,
    /// General lower bounds, k = 0..N-1.
    pub lg: Vec<DVector<f64>>,
    /// General upper bounds.
    pub ug: Vec<DVector<f64>>,
}

impl<const NX: usize, const NU: usize> OcpQp<NX, NU> {
    /// A QP of the given dimensions with zero data and no bounds.
    #[must_use]
    pub fn new(dims: QpDims) -> Self {
        let (n, nbx, ng) = (dims.n, dims.idxbx.len(), dims.ng);
        let inf = f64::INFINITY;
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
            C: DMatrix::zeros(ng, NX),
            D: DMatrix::zeros(ng, NU),
            lg: vec![DVector::from_element(ng, -inf); n],
            ug: vec![DVector::from_element(ng, inf); n],
            dims,
        }
    }

    /// Horizon N.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.dims.n
    }

    /// Checks the values an engine needs before it starts: every data block
    /// (a stage's dynamics, its cost, the terminal cost with x0, the general
    /// constraint matrices) finite and within [`MAX_MAGNITUDE`], every bound
    /// not NaN and, where finite, within it (infinite means none). Both
    /// engines run it on each cold solve.
    ///
    /// # Errors
    /// [`QpError::Numerical`] for non-finite data or a NaN bound,
    /// [`QpError::BadlyScaled`] beyond the limit, naming the block and stage.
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
            bounds(
                "bound",
                k,
                &mut self.lbu[k].iter().chain(self.ubu[k].iter()).chain(self.lg[k].iter()).chain(self.ug[k].iter()),
            )?;
        }
        data("terminal cost or x0", n, &[self.Q[n].as_slice(), self.q[n].as_slice(), self.x0.as_slice()])?;
        data("general constraint matrices", 0, &[self.C.as_slice(), self.D.as_slice()])?;
        for k in 0..=n {
            bounds("state bound", k, &mut self.lbx[k].iter().chain(self.ubx[k].iter()))?;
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
            ("lg", self.lg.len(), n),
            ("ug", self.ug.len(), n),
            ("C rows", self.C.nrows(), ng),
            ("D rows", self.D.nrows(), ng),
            ("C columns", self.C.ncols(), NX),
            ("D columns", self.D.ncols(), NU),
        ];
        check_counts("QP", &counts)?;
        if let Some(&bad) = self.dims.idxbx.iter().find(|&&i| i >= NX) {
            return Err(QpError::Setup(format!("QP `idxbx` holds {bad}, but the state has {NX} entries")));
        }
        check_rows("QP", "lbx", &self.lbx, nbx)?;
        check_rows("QP", "ubx", &self.ubx, nbx)?;
        check_rows("QP", "lg", &self.lg, ng)?;
        check_rows("QP", "ug", &self.ug, ng)
    }
}

/// One data block (e.g. a stage's cost) must be finite and within
/// [`MAX_MAGNITUDE`]: one vectorised pass, the exact culprit looked for only
/// when it fails. Used by [`OcpQp::check_values`] and by the hot start's
/// check of a new x0.
pub(crate) fn check_block(what: &str, stage: Option<usize>, parts: &[&[f64]]) -> Result<(), QpError> {
    if parts.iter().all(|p| within_magnitude(p, MAX_MAGNITUDE)) {
        return Ok(());
    }
    let at = stage.map(|k| format!(" at stage {k}")).unwrap_or_default();
    let magnitude = parts
        .iter()
        .map(|p| largest_magnitude(p))
        .fold(0.0f64, |a, m| if m.is_nan() || a.is_nan() { f64::NAN } else { a.max(m) });
    if magnitude.is_nan() {
        Err(QpError::Numerical(format!("non-finite {what}{at}")))
    } else {
        // Every entry may be in range while their sum is not: the block as
        // a whole is beyond what the arithmetic can carry.
        Err(QpError::BadlyScaled { what: format!("{what}{at}"), magnitude, limit: MAX_MAGNITUDE })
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

/// Every vector in `rows` has length `len`.
fn check_rows(what: &str, field: &str, rows: &[DVector<f64>], len: usize) -> Result<(), QpError> {
    match rows.iter().position(|v| v.len() != len) {
        None => Ok(()),
        Some(k) => Err(QpError::Setup(format!(
            "{what} `{field}` at stage {k} has {} entries, its dimensions need {len}",
            rows[k].len()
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
    /// General lower multipliers, k = 0..N-1.
    pub lam_lg: Vec<DVector<f64>>,
    /// General upper multipliers.
    pub lam_ug: Vec<DVector<f64>>,
}

impl<const NX: usize, const NU: usize> OcpQpSolution<NX, NU> {
    /// Checks that every vector has the length `dims` implies.
    ///
    /// # Errors
    /// [`QpError::Setup`] naming the first field that disagrees.
    pub fn check_shapes(&self, dims: &QpDims) -> Result<(), QpError> {
        let (n, nbx, ng) = (dims.n, dims.idxbx.len(), dims.ng);
        let counts = [
            ("x", self.x.len(), n + 1),
            ("u", self.u.len(), n),
            ("pi", self.pi.len(), n),
            ("lam_lbu", self.lam_lbu.len(), n),
            ("lam_ubu", self.lam_ubu.len(), n),
            ("lam_lbx", self.lam_lbx.len(), n + 1),
            ("lam_ubx", self.lam_ubx.len(), n + 1),
            ("lam_lg", self.lam_lg.len(), n),
            ("lam_ug", self.lam_ug.len(), n),
        ];
        check_counts("solution", &counts)?;
        check_rows("solution", "lam_lbx", &self.lam_lbx, nbx)?;
        check_rows("solution", "lam_ubx", &self.lam_ubx, nbx)?;
        check_rows("solution", "lam_lg", &self.lam_lg, ng)?;
        check_rows("solution", "lam_ug", &self.lam_ug, ng)
    }

    /// A zero solution for QPs of dimensions `dims`.
    #[must_use]
    pub fn new(dims: &QpDims) -> Self {
        let (n, nbx, ng) = (dims.n, dims.idxbx.len(), dims.ng);
        Self {
            x: vec![SVector::zeros(); n + 1],
            u: vec![SVector::zeros(); n],
            pi: vec![SVector::zeros(); n],
            lam_lbu: vec![SVector::zeros(); n],
            lam_ubu: vec![SVector::zeros(); n],
            lam_lbx: vec![DVector::zeros(nbx); n + 1],
            lam_ubx: vec![DVector::zeros(nbx); n + 1],
            lam_lg: vec![DVector::zeros(ng); n],
            lam_ug: vec![DVector::zeros(ng); n],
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
}
