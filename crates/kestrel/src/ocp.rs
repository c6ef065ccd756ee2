//! The optimal control problem: horizon, cost, bounds, references, parameters.
//!
//! Multiple shooting over `N` intervals of length `h` (or `h_k` each, on a
//! non-uniform grid: [`Ocp::with_steps`]), with one RK4 step per interval,
//! a linear least-squares cost in acados' LINEAR_LS convention and box and
//! general linear constraints:
//!
//! ```text
//! min  sum_{k<N} h_k ½‖Vx x_k + Vu u_k − yref_k‖²_W  +  ½‖Vx_e x_N − yref_e‖²_We
//! s.t. x_0 = x̂,   x_{k+1} = F(x_k, u_k, p_k, h_k)
//!      lbu_k ≤ u_k ≤ ubu_k,  lbx_k ≤ x_k[idxbx] ≤ ubx_k (k ≥ 1),  lg_k ≤ C x_k + D u_k ≤ ug_k
//! ```
//!
//! The stage term carries the factor `h_k` exactly as acados applies it, so
//! the optimum and the cost value agree with acados' `get_cost()`.
//!
//! Rows declared soft with [`Ocp::with_soft_rows`] may be violated at a
//! price: a violation `s ≥ 0` of either side costs `z s + ½ Z s²` per stage
//! ([`SoftPenalty`]), not multiplied by `h` (acados' convention for its
//! slack penalties `zl, zu, Zl, Zu`).
//! Everything that is only numbers can be changed between solves; each
//! setter validates and names the field and the stage in its error.
#![allow(non_snake_case)]

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::model::{BoundRow, ConstraintRow, CostDef, CostKind, Declaration, LinearRow};
use crate::qp::QpDims;
pub use crate::qp::{SoftRow, SoftRows};

/// The longest horizon [`Ocp::new`] accepts: far beyond any real-time use,
/// and small enough that the buffers of the OCP, the solver and the QP
/// (tens of kilobytes per stage) fit in memory.
pub const MAX_HORIZON: usize = 10_000;

/// Why problem data was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OcpError {
    /// Wrong length or shape.
    #[error("`{field}`{} has length {got}, expected {expected}", stage_suffix(*.stage))]
    Dimension {
        /// Field name.
        field: &'static str,
        /// Stage, if per stage.
        stage: Option<usize>,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// NaN or an infinity where a finite number is needed.
    #[error("`{field}`{}[{index}] is {value}, expected a finite number", stage_suffix(*.stage))]
    NonFinite {
        /// Field name.
        field: &'static str,
        /// Stage, if per stage.
        stage: Option<usize>,
        /// Entry.
        index: usize,
        /// Value.
        value: f64,
    },
    /// A lower bound above its upper bound.
    #[error("`{field}`{} entry {index}: lower bound {lower} > upper bound {upper}", stage_suffix(*.stage))]
    Bounds {
        /// Field name.
        field: &'static str,
        /// Stage.
        stage: Option<usize>,
        /// Entry.
        index: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// A stage index outside the horizon.
    #[error("stage {stage} is outside 0..={last} for `{field}`")]
    Stage {
        /// Field name.
        field: &'static str,
        /// Given stage.
        stage: usize,
        /// Last valid stage.
        last: usize,
    },
    /// No declared row or cost output has this name.
    #[error("no {what} named `{name}`; the OCP has {known:?}")]
    UnknownName {
        /// What was looked up (`row`, `cost output`, ...).
        what: &'static str,
        /// The name given.
        name: String,
        /// The names that exist.
        known: Vec<&'static str>,
    },
    /// A structural setting is invalid (horizon, step, weights).
    #[error("invalid `{field}`: {reason}")]
    Invalid {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

fn stage_suffix(stage: Option<usize>) -> String {
    stage.map(|k| format!(" at stage {k}")).unwrap_or_default()
}

fn check_len(field: &'static str, stage: Option<usize>, expected: usize, values: &[f64]) -> Result<(), OcpError> {
    if values.len() != expected {
        return Err(OcpError::Dimension { field, stage, expected, got: values.len() });
    }
    Ok(())
}

/// A cost needs at least one output, and `ny` must match the given data
/// before `ny * nx` is formed (so a huge `ny` cannot overflow it).
fn check_output_count(field: &'static str, ny: usize, nx: usize, nu: usize, vx_len: usize) -> Result<(), OcpError> {
    if ny == 0 {
        return Err(OcpError::Invalid { field, reason: "a cost needs at least one output row".into() });
    }
    let fits = ny.checked_mul(ny).is_some() && ny.checked_mul(nu).is_some() && ny.checked_mul(nx) == Some(vx_len);
    if !fits {
        return Err(OcpError::Invalid { field, reason: format!("{ny} rows do not match {vx_len} entries of Vx") });
    }
    Ok(())
}

/// [`OcpError::NonFinite`] at the first entry that [`ensure_finite`]
/// would reject.
///
/// [`ensure_finite`]: crate::error::ensure_finite
pub(crate) fn check_finite(field: &'static str, stage: Option<usize>, values: &[f64]) -> Result<(), OcpError> {
    match crate::error::first_non_finite(values) {
        None => Ok(()),
        Some(index) => Err(OcpError::NonFinite { field, stage, index, value: values[index] }),
    }
}

/// Bounds may be infinite (no bound) but not NaN, and `lower <= upper`.
fn check_bounds(field: &'static str, stage: Option<usize>, lower: &[f64], upper: &[f64]) -> Result<(), OcpError> {
    for (index, (&lo, &up)) in lower.iter().zip(upper).enumerate() {
        if lo.is_nan() || up.is_nan() || lo == f64::INFINITY || up == f64::NEG_INFINITY {
            let value = if lo.is_nan() || lo == f64::INFINITY { lo } else { up };
            return Err(OcpError::NonFinite { field, stage, index, value });
        }
        if lo > up {
            return Err(OcpError::Bounds { field, stage, index, lower: lo, upper: up });
        }
    }
    Ok(())
}

/// The structure of an OCP: what fixes memory and sparsity.
#[derive(Debug, Clone, PartialEq)]
pub struct OcpDims {
    /// Number of shooting intervals N.
    pub horizon: usize,
    /// Length `h_k` of each shooting interval, k = 0..N-1 (s): all equal
    /// unless [`Ocp::with_steps`] gave a non-uniform grid.
    pub steps: Vec<f64>,
    /// Stage cost output size (rows of `Vx`, `Vu`).
    pub ny: usize,
    /// Terminal cost output size (rows of `Vx_e`).
    pub ny_e: usize,
    /// State components with box bounds (stages 1..N).
    pub idxbx: Vec<usize>,
    /// General linear constraints per stage.
    pub ng: usize,
    /// The model's path-constraint rows the OCP uses ([`Ocp::with_constraints`]);
    /// in the QP they follow the `ng` linear rows, and they are its terminal rows.
    pub nh: usize,
    /// Rows that may be violated at a price ([`Ocp::with_soft_rows`]).
    pub soft: SoftRows,
}

impl OcpDims {
    /// The QP dimensions of the OCP (one QP row per OCP row).
    #[must_use]
    pub fn qp_dims(&self) -> QpDims {
        QpDims {
            ng: self.ng + self.nh,
            ng_e: self.nh,
            soft: self.soft.clone(),
            ..QpDims::new(self.horizon, self.idxbx.clone())
        }
    }
}

/// The price of violating one soft row: L1 (`l1_*`, the `z` of acados) and
/// L2 (`l2_*`, its `Z`) penalties for each side; the cost of a violation `s`
/// is `l1 s + ½ l2 s²`. An L1 penalty above the multiplier the hard row
/// would need keeps the row exact whenever it can be met.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SoftPenalty {
    /// L1 penalty of the lower side.
    pub l1_lower: f64,
    /// L1 penalty of the upper side.
    pub l1_upper: f64,
    /// L2 penalty of the lower side.
    pub l2_lower: f64,
    /// L2 penalty of the upper side.
    pub l2_upper: f64,
}

impl SoftPenalty {
    /// The same penalties on both sides.
    #[must_use]
    pub fn both_sides(l1: f64, l2: f64) -> Self {
        Self { l1_lower: l1, l1_upper: l1, l2_lower: l2, l2_upper: l2 }
    }

    fn check(&self, stage: usize) -> Result<(), OcpError> {
        let values = [self.l1_lower, self.l1_upper, self.l2_lower, self.l2_upper];
        check_finite("soft penalty", Some(stage), &values)?;
        check_nonnegative("soft penalty", &values)
    }
}

/// An OCP for a model with `NX` states, `NU` inputs and `NP` parameters.
#[derive(Debug, Clone)]
pub struct Ocp<const NX: usize, const NU: usize, const NP: usize> {
    dims: OcpDims,
    vx: DMatrix<f64>,
    vu: DMatrix<f64>,
    /// The stage weight `W` per stage.
    w: Vec<DMatrix<f64>>,
    vx_e: DMatrix<f64>,
    w_e: DMatrix<f64>,
    yref: Vec<DVector<f64>>,
    yref_e: DVector<f64>,
    params: Vec<SVector<f64, NP>>,
    x0: SVector<f64, NX>,
    lbu: Vec<SVector<f64, NU>>,
    ubu: Vec<SVector<f64, NU>>,
    lbx: Vec<DVector<f64>>,
    ubx: Vec<DVector<f64>>,
    C: DMatrix<f64>,
    D: DMatrix<f64>,
    lg: Vec<DVector<f64>>,
    ug: Vec<DVector<f64>>,
    /// Penalties per stage, in the order of [`QpDims::soft_rows`].
    penalties: Vec<Vec<SoftPenalty>>,
    /// The path-constraint rows and their bounds per stage, k = 0..N.
    constraint_rows: &'static [ConstraintRow],
    lh: Vec<DVector<f64>>,
    uh: Vec<DVector<f64>>,
    /// The declared cost, if the OCP uses one ([`Ocp::with_cost`]).
    cost_def: Option<&'static CostDef>,
    /// The declared rows ([`Ocp::from_declaration`]): the linear rows are
    /// the general rows `0..linear.len()`, the state bounds `idxbx`, in order.
    declared: Declaration,
    // Derived from the weights: Gauss-Newton blocks (exact for LS costs)
    // and the reference gradients, so a linearisation is fixed-size work.
    hess: Vec<CostBlocks<NX, NU>>,
    hess_e: SMatrix<f64, NX, NX>,
    grad_ref: Vec<(SVector<f64, NX>, SVector<f64, NU>)>,
    grad_ref_e: SVector<f64, NX>,
    // h Vx' W, h Vu' W and Vx_e' We: map a reference to its gradient.
    ref_map_x: Vec<DMatrix<f64>>,
    ref_map_u: Vec<DMatrix<f64>>,
    ref_map_e: DMatrix<f64>,
}

/// Work vectors of [`Ocp::cost_with`] (stage and terminal output residuals
/// and their weighted images), sized on first use.
#[derive(Debug, Clone, Default)]
pub struct CostScratch {
    stage: (DVector<f64>, DVector<f64>),
    terminal: (DVector<f64>, DVector<f64>),
}

/// The constant Hessian blocks of a stage's linear least-squares cost.
#[derive(Debug, Clone)]
pub struct CostBlocks<const NX: usize, const NU: usize> {
    /// `h Vx' W Vx`.
    pub Q: SMatrix<f64, NX, NX>,
    /// `h Vu' W Vx`.
    pub S: SMatrix<f64, NU, NX>,
    /// `h Vu' W Vu`.
    pub R: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize, const NP: usize> Ocp<NX, NU, NP> {
    /// An OCP with cost `y = [x; u]`, `y_e = x` (identity selections), unit
    /// weights, zero references, no bounds and parameters `params`.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] for `horizon == 0`, a non-positive step, or
    /// an `idxbx` entry out of range; parameter errors as in
    /// [`Ocp::set_parameters`].
    pub fn new(horizon: usize, step: f64, params: &[f64], idxbx: Vec<usize>, ng: usize) -> Result<Self, OcpError> {
        if horizon == 0 || horizon > MAX_HORIZON {
            return Err(OcpError::Invalid {
                field: "horizon",
                reason: format!("must be in 1..={MAX_HORIZON}, got {horizon}"),
            });
        }
        if !(step.is_finite() && step > 0.0) {
            return Err(OcpError::Invalid {
                field: "step",
                reason: format!("must be positive and finite, got {step}"),
            });
        }
        if let Some(&bad) = idxbx.iter().find(|&&i| i >= NX) {
            return Err(OcpError::Invalid { field: "idxbx", reason: format!("index {bad} >= nx = {NX}") });
        }
        let mut sorted = idxbx.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != idxbx.len() {
            return Err(OcpError::Invalid { field: "idxbx", reason: "indices must be distinct".into() });
        }
        check_len("parameters", None, NP, params)?;
        check_finite("parameters", None, params)?;
        let (ny, ny_e, nbx) = (NX + NU, NX, idxbx.len());
        let mut vx = DMatrix::zeros(ny, NX);
        let mut vu = DMatrix::zeros(ny, NU);
        vx.view_mut((0, 0), (NX, NX)).fill_with_identity();
        vu.view_mut((NX, 0), (NU, NU)).fill_with_identity();
        let inf = f64::INFINITY;
        let mut ocp = Self {
            dims: OcpDims {
                horizon,
                steps: vec![step; horizon],
                ny,
                ny_e,
                idxbx,
                ng,
                nh: 0,
                soft: SoftRows::default(),
            },
            vx,
            vu,
            w: vec![DMatrix::identity(ny, ny); horizon],
            vx_e: DMatrix::identity(NX, NX),
            w_e: DMatrix::identity(NX, NX),
            yref: vec![DVector::zeros(ny); horizon],
            yref_e: DVector::zeros(ny_e),
            params: vec![SVector::from_column_slice(params); horizon],
            x0: SVector::zeros(),
            lbu: vec![SVector::repeat(-inf); horizon],
            ubu: vec![SVector::repeat(inf); horizon],
            lbx: vec![DVector::from_element(nbx, -inf); horizon + 1],
            ubx: vec![DVector::from_element(nbx, inf); horizon + 1],
            C: DMatrix::zeros(ng, NX),
            D: DMatrix::zeros(ng, NU),
            lg: vec![DVector::from_element(ng, -inf); horizon],
            ug: vec![DVector::from_element(ng, inf); horizon],
            penalties: vec![Vec::new(); horizon + 1],
            constraint_rows: &[],
            lh: vec![DVector::zeros(0); horizon + 1],
            uh: vec![DVector::zeros(0); horizon + 1],
            cost_def: None,
            declared: Declaration::default(),
            hess: vec![CostBlocks { Q: SMatrix::zeros(), S: SMatrix::zeros(), R: SMatrix::zeros() }; horizon],
            hess_e: SMatrix::zeros(),
            grad_ref: vec![(SVector::zeros(), SVector::zeros()); horizon],
            grad_ref_e: SVector::zeros(),
            ref_map_x: vec![DMatrix::zeros(NX, ny); horizon],
            ref_map_u: vec![DMatrix::zeros(NU, ny); horizon],
            ref_map_e: DMatrix::zeros(NX, ny_e),
        };
        ocp.refresh_cost();
        Ok(ocp)
    }

    /// The structure.
    #[must_use]
    pub fn dims(&self) -> &OcpDims {
        &self.dims
    }

    /// Uses the model's path-constraint rows (`M::CONSTRAINTS`), with their
    /// default bounds on stages 1..N-1, at stage 0 for rows marked initial
    /// and at stage N for rows marked terminal (the declared penalties are
    /// not applied here: [`Ocp::from_declaration`] does that). In the QP and in
    /// [`SoftRows::general`] they are the general rows `ng..ng + nh`, and
    /// the terminal rows `0..nh` ([`SoftRows::general_e`]). Structural: call
    /// it before building the solver.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] for a model without rows or if soft rows are
    /// already declared (declare them after this).
    pub fn with_constraints(mut self, rows: &'static [ConstraintRow]) -> Result<Self, OcpError> {
        if rows.is_empty() {
            return Err(OcpError::Invalid {
                field: "constraints",
                reason: "the model declares no path constraints".into(),
            });
        }
        if self.dims.soft != SoftRows::default() {
            return Err(OcpError::Invalid {
                field: "constraints",
                reason: "declare the soft rows after the path constraints".into(),
            });
        }
        let n = self.dims.horizon;
        let inf = f64::INFINITY;
        let bounds = |side: fn(&ConstraintRow) -> f64, none: f64| -> Vec<DVector<f64>> {
            (0..=n)
                .map(|k| {
                    DVector::from_iterator(
                        rows.len(),
                        rows.iter().map(|r| if active(k, n, r) { side(r) } else { none }),
                    )
                })
                .collect()
        };
        self.lh = bounds(|r| r.lower, -inf);
        self.uh = bounds(|r| r.upper, inf);
        self.constraint_rows = rows;
        self.dims.nh = rows.len();
        Ok(self)
    }

    /// The path-constraint rows in use (empty without [`Ocp::with_constraints`]).
    #[must_use]
    pub fn constraint_rows(&self) -> &'static [ConstraintRow] {
        self.constraint_rows
    }

    /// The index of the path-constraint row called `name`.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] naming the rows that exist.
    pub fn constraint_index(&self, name: &str) -> Result<usize, OcpError> {
        self.constraint_rows.iter().position(|r| r.name == name).ok_or_else(|| OcpError::Invalid {
            field: "constraint",
            reason: format!(
                "no path constraint named `{name}`; the OCP has {:?}",
                self.constraint_rows.iter().map(|r| r.name).collect::<Vec<_>>()
            ),
        })
    }

    /// Sets the bounds of path-constraint row `row` at stage `k` (0..=N;
    /// infinite means none).
    ///
    /// # Errors
    /// Stage or row out of range, NaN or `lower > upper`, naming the row.
    pub fn set_constraint_bounds(&mut self, k: usize, row: usize, lower: f64, upper: f64) -> Result<(), OcpError> {
        self.check_stage("constraint bounds", k, self.dims.horizon)?;
        let Some(r) = self.constraint_rows.get(row) else {
            return Err(OcpError::Invalid {
                field: "constraint",
                reason: format!("row {row} is beyond the {} path constraints", self.dims.nh),
            });
        };
        check_bounds(r.name, Some(k), &[lower], &[upper])?;
        if k == self.dims.horizon && !r.terminal && (lower.is_finite() || upper.is_finite()) {
            return Err(OcpError::Invalid {
                field: "constraint",
                reason: format!("`{}` is not a terminal row (it may depend on the inputs)", r.name),
            });
        }
        self.lh[k][row] = lower;
        self.uh[k][row] = upper;
        Ok(())
    }

    /// Bounds of the path constraints at stage `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N.
    #[must_use]
    pub fn constraint_bounds(&self, k: usize) -> (&DVector<f64>, &DVector<f64>) {
        (&self.lh[k], &self.uh[k])
    }

    /// An OCP with the constraints a model file declares ([`crate::Model::declaration`]),
    /// their default bounds and penalties: the linear rows become the
    /// general rows `C x + D u` (`ng` of them, in declaration order), the
    /// kernel rows follow them ([`Ocp::with_constraints`]), the state bounds
    /// are `idxbx` (stages 1..N), the input bounds `lbu`, `ubu` (0..N-1);
    /// declared-soft rows are soft with their default penalties. The cost is
    /// [`Ocp::new`]'s; give it a declared one with [`Ocp::with_cost`]. Change
    /// the numbers by name afterwards with [`Ocp::set_bounds`],
    /// [`Ocp::set_penalty`] and their `set_all_*` forms.
    ///
    /// # Errors
    /// As [`Ocp::new`]; [`OcpError::Invalid`] for a declaration that does not
    /// fit the dimensions (a `c`/`d` of the wrong length, an index out of
    /// range) or holds invalid defaults, naming the row.
    pub fn from_declaration(horizon: usize, step: f64, params: &[f64], decl: &Declaration) -> Result<Self, OcpError> {
        let idxbx = decl.state_bounds.iter().map(|b| b.index).collect();
        let ng = decl.linear.len();
        let mut ocp = Self::new(horizon, step, params, idxbx, ng)?;
        let invalid = |name: &str, reason: &str| OcpError::Invalid {
            field: "declaration",
            reason: format!("row `{name}`: {reason}"),
        };
        let mut c = DMatrix::zeros(ng, NX);
        let mut d = DMatrix::zeros(ng, NU);
        for (g, row) in decl.linear.iter().enumerate() {
            if row.c.len() != NX || row.d.len() != NU {
                return Err(invalid(
                    row.name,
                    &format!("{} + {} coefficients for {NX} states and {NU} inputs", row.c.len(), row.d.len()),
                ));
            }
            check_finite(row.name, None, row.c)?;
            check_finite(row.name, None, row.d)?;
            c.row_mut(g).copy_from_slice(row.c);
            d.row_mut(g).copy_from_slice(row.d);
        }
        (ocp.C, ocp.D) = (c, d);
        if let Some(b) = decl.input_bounds.iter().find(|b| b.index >= NU) {
            return Err(invalid(b.name, "input index out of range"));
        }
        let mut inputs: Vec<usize> = decl.input_bounds.iter().map(|b| b.index).collect();
        inputs.sort_unstable();
        inputs.dedup();
        if inputs.len() != decl.input_bounds.len() {
            return Err(OcpError::Invalid { field: "declaration", reason: "an input is bounded twice".into() });
        }
        if !decl.constraints.is_empty() {
            ocp = ocp.with_constraints(decl.constraints)?;
        }
        ocp.declared = *decl;
        let soft = SoftRows {
            input: decl.input_bounds.iter().filter(|b| b.soft.is_some()).map(|b| b.index).collect(),
            state: (0..decl.state_bounds.len()).filter(|&b| decl.state_bounds[b].soft.is_some()).collect(),
            general: (0..ng)
                .filter(|&g| decl.linear[g].soft.is_some())
                .chain((0..decl.constraints.len()).filter(|&i| decl.constraints[i].soft.is_some()).map(|i| ng + i))
                .collect(),
            general_e: (0..decl.constraints.len())
                .filter(|&i| decl.constraints[i].soft.is_some() && decl.constraints[i].terminal)
                .collect(),
        };
        ocp = ocp.with_soft_rows(soft)?;
        for name in ocp.row_names() {
            let (lower, upper, soft) = ocp.declared_defaults(ocp.find_row(name)?);
            ocp.set_all_bounds(name, lower, upper)?;
            if let Some(penalty) = soft {
                ocp.set_all_penalties(name, penalty)?;
            }
        }
        Ok(ocp)
    }

    /// The names of the declared rows ([`Ocp::from_declaration`]): linear
    /// rows, kernel rows, state bounds, input bounds.
    #[must_use]
    pub fn row_names(&self) -> Vec<&'static str> {
        let d = &self.declared;
        let linear = d.linear.iter().map(|r| r.name);
        let kernel = self.constraint_rows.iter().map(|r| r.name);
        let bounds = d.state_bounds.iter().chain(d.input_bounds).map(|b| b.name);
        linear.chain(kernel).chain(bounds).collect()
    }

    fn find_row(&self, name: &str) -> Result<Declared, OcpError> {
        let d = &self.declared;
        if let Some(g) = d.linear.iter().position(|r| r.name == name) {
            return Ok(Declared::Linear(g));
        }
        if let Some(i) = self.constraint_rows.iter().position(|r| r.name == name) {
            return Ok(Declared::Kernel(i));
        }
        if let Some(b) = d.state_bounds.iter().position(|r| r.name == name) {
            return Ok(Declared::State(b));
        }
        if let Some(j) = d.input_bounds.iter().find(|r| r.name == name) {
            return Ok(Declared::Input(j.index));
        }
        Err(OcpError::UnknownName { what: "row", name: name.into(), known: self.row_names() })
    }

    /// The declared row's name, and its default bounds and penalties.
    fn declared_defaults(&self, row: Declared) -> (f64, f64, Option<SoftPenalty>) {
        let d = &self.declared;
        let bound = |b: &BoundRow| (b.lower, b.upper, b.soft);
        match row {
            Declared::Linear(g) => {
                let r: &LinearRow = &d.linear[g];
                (r.lower, r.upper, r.soft)
            }
            Declared::Kernel(i) => {
                let r = &self.constraint_rows[i];
                (r.lower, r.upper, r.soft)
            }
            Declared::State(b) => bound(&d.state_bounds[b]),
            Declared::Input(j) => {
                d.input_bounds.iter().find(|b| b.index == j).map_or((f64::NEG_INFINITY, f64::INFINITY, None), bound)
            }
        }
    }

    fn row_name(&self, row: Declared) -> &'static str {
        let d = &self.declared;
        match row {
            Declared::Linear(g) => d.linear[g].name,
            Declared::Kernel(i) => self.constraint_rows[i].name,
            Declared::State(b) => d.state_bounds[b].name,
            Declared::Input(j) => d.input_bounds.iter().find(|b| b.index == j).map_or("?", |b| b.name),
        }
    }

    /// The stages where a declared row holds by default.
    fn default_stages(&self, row: Declared) -> impl Iterator<Item = usize> + use<NX, NU, NP> {
        let n = self.dims.horizon;
        let (first, last) = match row {
            Declared::Linear(g) => (usize::from(!self.declared.linear[g].initial), n - 1),
            Declared::Kernel(i) => {
                let r = &self.constraint_rows[i];
                (usize::from(!r.initial), if r.terminal { n } else { n - 1 })
            }
            Declared::State(_) => (1, n),
            Declared::Input(_) => (0, n - 1),
        };
        first..=last
    }

    /// Sets the bounds of the declared row `name` ([`Ocp::row_names`]) at
    /// stage `k` (infinite means none): a linear row or an input bound on
    /// 0..N-1, a state bound on 1..N, a path constraint on 0..N (N only for
    /// a terminal row).
    ///
    /// # Errors
    /// [`OcpError::UnknownName`] for a name that is no row,
    /// [`OcpError::Stage`] for a stage where the row does not exist, NaN or
    /// `lower > upper`, all naming the row.
    pub fn set_bounds(&mut self, k: usize, name: &str, lower: f64, upper: f64) -> Result<(), OcpError> {
        let row = self.find_row(name)?;
        let field = self.row_name(row);
        let n = self.dims.horizon;
        match row {
            Declared::Kernel(i) => return self.set_constraint_bounds(k, i, lower, upper),
            Declared::State(_) if k == 0 || k > n => return Err(OcpError::Stage { field, stage: k, last: n }),
            Declared::Linear(_) | Declared::Input(_) => self.check_stage(field, k, n - 1)?,
            Declared::State(_) => {}
        }
        check_bounds(field, Some(k), &[lower], &[upper])?;
        match row {
            Declared::Linear(g) => (self.lg[k][g], self.ug[k][g]) = (lower, upper),
            Declared::State(b) => (self.lbx[k][b], self.ubx[k][b]) = (lower, upper),
            Declared::Input(j) => (self.lbu[k][j], self.ubu[k][j]) = (lower, upper),
            Declared::Kernel(_) => {}
        }
        Ok(())
    }

    /// [`Ocp::set_bounds`] on every stage where the row holds by default
    /// (its declared stages; the others keep no bound).
    ///
    /// # Errors
    /// As [`Ocp::set_bounds`].
    pub fn set_all_bounds(&mut self, name: &str, lower: f64, upper: f64) -> Result<(), OcpError> {
        let row = self.find_row(name)?;
        for k in self.default_stages(row) {
            self.set_bounds(k, name, lower, upper)?;
        }
        Ok(())
    }

    /// The QP soft row of declared row `row` at stage `k`, if it is soft there.
    fn soft_row(&self, k: usize, row: Declared) -> Option<SoftRow> {
        let soft = match row {
            Declared::Linear(g) if k < self.dims.horizon => SoftRow::General(g),
            Declared::Kernel(i) if k < self.dims.horizon => SoftRow::General(self.dims.ng + i),
            Declared::Kernel(i) => SoftRow::General(i),
            Declared::State(b) => SoftRow::State(b),
            Declared::Input(j) => SoftRow::Input(j),
            Declared::Linear(_) => return None,
        };
        self.dims.qp_dims().soft_rows(k).any(|r| r == soft).then_some(soft)
    }

    /// Sets the penalties of the declared soft row `name` at stage `k`.
    ///
    /// # Errors
    /// [`OcpError::UnknownName`] for a name that is no row, [`OcpError::Stage`]
    /// beyond N, [`OcpError::Invalid`] if the row is not soft at stage `k`,
    /// negative or non-finite penalties.
    pub fn set_penalty(&mut self, k: usize, name: &str, penalty: SoftPenalty) -> Result<(), OcpError> {
        let row = self.find_row(name)?;
        let field = self.row_name(row);
        self.check_stage(field, k, self.dims.horizon)?;
        let values = [penalty.l1_lower, penalty.l1_upper, penalty.l2_lower, penalty.l2_upper];
        check_finite(field, Some(k), &values)?;
        check_nonnegative(field, &values)?;
        let Some(soft) = self.soft_row(k, row) else {
            return Err(OcpError::Invalid { field, reason: format!("`{field}` is not a soft row at stage {k}") });
        };
        self.set_soft_penalty(k, soft, penalty)
    }

    /// [`Ocp::set_penalty`] on every stage where the row is soft.
    ///
    /// # Errors
    /// As [`Ocp::set_penalty`]; a row that is soft at no stage is an error.
    pub fn set_all_penalties(&mut self, name: &str, penalty: SoftPenalty) -> Result<(), OcpError> {
        let row = self.find_row(name)?;
        let stages: Vec<usize> = (0..=self.dims.horizon).filter(|&k| self.soft_row(k, row).is_some()).collect();
        if stages.is_empty() {
            let field = self.row_name(row);
            return Err(OcpError::Invalid { field, reason: format!("`{field}` is not a soft row") });
        }
        for k in stages {
            self.set_penalty(k, name, penalty)?;
        }
        Ok(())
    }

    /// Declares which rows are soft (the same at every stage where the row
    /// exists); their penalties start at zero, set them with
    /// [`Ocp::set_soft_penalty`]. This fixes the structure, so it comes
    /// before the solver is built.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] for an index that names no row (an input
    /// beyond NU, a state bound beyond `idxbx`, a general row beyond `ng`)
    /// or a row named twice.
    pub fn with_soft_rows(mut self, soft: SoftRows) -> Result<Self, OcpError> {
        let dims = QpDims { soft, ..self.dims.qp_dims() };
        dims.validate(NX, NU).map_err(|e| OcpError::Invalid { field: "soft", reason: e.to_string() })?;
        self.penalties = (0..=self.dims.horizon).map(|k| vec![SoftPenalty::default(); dims.soft_count(k)]).collect();
        self.dims.soft = dims.soft;
        Ok(self)
    }

    /// Sets the penalties of soft row `row` at stage `k`.
    ///
    /// # Errors
    /// [`OcpError::Stage`] beyond N, [`OcpError::Invalid`] if the row is
    /// not soft (or does not exist) at stage `k`, negative or non-finite
    /// penalties.
    pub fn set_soft_penalty(&mut self, k: usize, row: SoftRow, penalty: SoftPenalty) -> Result<(), OcpError> {
        self.check_stage("soft penalty", k, self.dims.horizon)?;
        penalty.check(k)?;
        let position = self.dims.qp_dims().soft_rows(k).position(|r| r == row);
        let Some(i) = position else {
            return Err(OcpError::Invalid {
                field: "soft penalty",
                reason: format!("{row:?} is not a soft row at stage {k}"),
            });
        };
        self.penalties[k][i] = penalty;
        Ok(())
    }

    /// Sets the penalties of soft row `row` at every stage where it exists.
    ///
    /// # Errors
    /// As [`Ocp::set_soft_penalty`].
    pub fn set_all_soft_penalties(&mut self, row: SoftRow, penalty: SoftPenalty) -> Result<(), OcpError> {
        let dims = self.dims.qp_dims();
        for k in 0..=self.dims.horizon {
            if dims.soft_rows(k).any(|r| r == row) {
                self.set_soft_penalty(k, row, penalty)?;
            }
        }
        Ok(())
    }

    /// The penalties of stage `k`, in the order of [`QpDims::soft_rows`].
    ///
    /// # Panics
    /// If `k` is beyond stage N ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn soft_penalties(&self, k: usize) -> &[SoftPenalty] {
        &self.penalties[k]
    }

    /// The price of the soft rows' violations at stage `k` for `(x, u)`
    /// (`u` is `None` at stage N), and the largest violation.
    ///
    /// # Panics
    /// If `k` is beyond stage N.
    #[must_use]
    pub fn soft_cost(&self, k: usize, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> (f64, f64) {
        let (mut cost, mut largest) = (0.0, 0.0f64);
        let rows = self.dims.soft.at_stage(k, self.dims.horizon);
        for (row, p) in rows.zip(&self.penalties[k]) {
            // Path-constraint rows (and all terminal general rows) are priced
            // by the solver, which evaluates them.
            if matches!(row, SoftRow::General(g) if g >= self.dims.ng || k == self.dims.horizon) {
                continue;
            }
            let (v, lb, ub) = match row {
                SoftRow::Input(j) => (u.map_or(0.0, |u| u[j]), self.lbu[k][j], self.ubu[k][j]),
                SoftRow::State(b) => (x[self.dims.idxbx[b]], self.lbx[k][b], self.ubx[k][b]),
                SoftRow::General(g) => {
                    let mut v: f64 = (0..NX).map(|j| self.C[(g, j)] * x[j]).sum();
                    if let Some(u) = u {
                        v += (0..NU).map(|j| self.D[(g, j)] * u[j]).sum::<f64>();
                    }
                    (v, self.lg[k][g], self.ug[k][g])
                }
            };
            let (below, above) = ((lb - v).max(0.0), (v - ub).max(0.0));
            cost += p.l1_lower * below + 0.5 * p.l2_lower * below * below;
            cost += p.l1_upper * above + 0.5 * p.l2_upper * above * above;
            largest = largest.max(below).max(above);
        }
        (cost, largest)
    }

    /// Horizon N.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.dims.horizon
    }

    /// Length `h_k` of shooting interval `k` (s); the last one for `k >= N`.
    #[must_use]
    pub fn step(&self, k: usize) -> f64 {
        self.dims.steps[k.min(self.dims.horizon - 1)]
    }

    /// The interval lengths `h_0 .. h_{N-1}` (s).
    #[must_use]
    pub fn steps(&self) -> &[f64] {
        &self.dims.steps
    }

    /// Whether all intervals have the same length.
    #[must_use]
    pub fn is_uniform(&self) -> bool {
        self.dims.steps.iter().all(|&h| h == self.dims.steps[0])
    }

    /// The time of node `k` from the start of the horizon, `h_0 + ... + h_{k-1}`
    /// (s); `k` up to N.
    #[must_use]
    pub fn node_time(&self, k: usize) -> f64 {
        self.dims.steps[..k.min(self.dims.horizon)].iter().sum()
    }

    /// A non-uniform shooting grid: interval `k` has length `steps[k]`, as
    /// acados' `time_steps`. Short intervals first and long ones later
    /// resolve the first moves finely at the cost of a few more stages.
    /// Every stage's cost is weighted by its own interval length, so the
    /// objective stays an approximation of the same integral; the soft-row
    /// penalties are per stage, not per second (acados' convention), so
    /// short stages count a violation more often per second.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] for a length other than N or a step that is not
    /// positive and finite.
    pub fn with_steps(mut self, steps: &[f64]) -> Result<Self, OcpError> {
        self.set_steps(steps)?;
        Ok(self)
    }

    /// [`Ocp::with_steps`] on an existing OCP.
    ///
    /// # Errors
    /// As [`Ocp::with_steps`]; the OCP is unchanged then.
    pub fn set_steps(&mut self, steps: &[f64]) -> Result<(), OcpError> {
        let n = self.dims.horizon;
        if steps.len() != n {
            return Err(OcpError::Invalid {
                field: "steps",
                reason: format!("{} interval lengths for a horizon of {n}", steps.len()),
            });
        }
        if let Some((k, &h)) = steps.iter().enumerate().find(|(_, h)| !(h.is_finite() && **h > 0.0)) {
            return Err(OcpError::Invalid {
                field: "steps",
                reason: format!("interval {k} must be positive and finite, got {h}"),
            });
        }
        self.dims.steps.copy_from_slice(steps);
        self.refresh_cost();
        Ok(())
    }

    fn check_stage(&self, field: &'static str, stage: usize, last: usize) -> Result<(), OcpError> {
        if stage > last { Err(OcpError::Stage { field, stage, last }) } else { Ok(()) }
    }

    /// Uses a cost declared in the model source (one of the model's
    /// [`crate::Model::COSTS`]): a least-squares residual with unit weights
    /// and zero references (set them with [`Ocp::set_weight_diag`],
    /// [`Ocp::set_yref`], ...), or a general cost. Linear residuals become
    /// this OCP's `Vx`, `Vu`, `Vx_e`; the solver evaluates the other terms
    /// with the model's kernels.
    ///
    /// # Errors
    /// [`OcpError::Invalid`] for matrices that do not match the sizes.
    pub fn with_cost(mut self, def: &'static CostDef) -> Result<Self, OcpError> {
        let (ny, ny_e) = (def.ny, def.ny_e);
        let matrix = |m: Option<&[f64]>, rows: usize, cols: usize, field: &'static str| match m {
            None => Ok(DMatrix::zeros(rows, cols)),
            Some(m) if m.len() == rows * cols => {
                check_finite(field, None, m)?;
                Ok(DMatrix::from_column_slice(rows, cols, m))
            }
            Some(m) => Err(OcpError::Invalid {
                field,
                reason: format!("cost `{}`: {} entries, expected {rows} x {cols}", def.name, m.len()),
            }),
        };
        self.vx = matrix(def.vx, ny, NX, "Vx")?;
        self.vu = matrix(def.vu, ny, NU, "Vu")?;
        self.vx_e = matrix(def.vx_e, ny_e, NX, "Vx_e")?;
        self.w = vec![DMatrix::identity(ny, ny); self.dims.horizon];
        self.w_e = DMatrix::identity(ny_e, ny_e);
        self.yref = vec![DVector::zeros(ny); self.dims.horizon];
        self.yref_e = DVector::zeros(ny_e);
        (self.dims.ny, self.dims.ny_e) = (ny, ny_e);
        self.ref_map_x = vec![DMatrix::zeros(NX, ny); self.dims.horizon];
        self.ref_map_u = vec![DMatrix::zeros(NU, ny); self.dims.horizon];
        self.ref_map_e = DMatrix::zeros(NX, ny_e);
        self.cost_def = Some(def);
        self.refresh_cost();
        Ok(self)
    }

    /// The declared cost the OCP uses, if any.
    #[must_use]
    pub fn declared_cost(&self) -> Option<&'static CostDef> {
        self.cost_def
    }

    /// Whether every cost term is linear least squares (evaluated here,
    /// without the model's kernels).
    #[must_use]
    pub fn cost_is_linear(&self) -> bool {
        self.cost_def.is_none_or(|d| d.stage_is_linear() && d.terminal_is_linear())
    }

    /// The stage weight `W` of stage `k`.
    ///
    /// # Panics
    /// If `k >= N`.
    #[must_use]
    pub fn weight(&self, k: usize) -> &DMatrix<f64> {
        &self.w[k]
    }

    /// The terminal weight `W_e`.
    #[must_use]
    pub fn terminal_weight(&self) -> &DMatrix<f64> {
        &self.w_e
    }

    /// An error if the OCP's stage (`terminal`: terminal) term is a
    /// declared nonlinear one, which has no matrices to set.
    fn check_linear_term(&self, field: &'static str, terminal: bool) -> Result<(), OcpError> {
        match self.cost_def {
            Some(d) if !(if terminal { d.terminal_is_linear() } else { d.stage_is_linear() }) => {
                let what = if d.kind == CostKind::General { "general" } else { "nonlinear least-squares" };
                Err(OcpError::Invalid {
                    field,
                    reason: format!("the cost is the declared {what} cost `{}`, which has no matrices to set", d.name),
                })
            }
            _ => Ok(()),
        }
    }

    /// Sets the stage cost `y = Vx x + Vu u` (ny × NX, ny × NU, column-major
    /// slices) and its weight `W` (ny × ny, symmetric positive semidefinite).
    /// Changing `ny` resets the stage references to zero.
    ///
    /// # Errors
    /// Shape, finiteness or symmetry errors naming the field, or a declared
    /// nonlinear stage cost.
    pub fn set_stage_cost(&mut self, ny: usize, vx: &[f64], vu: &[f64], w: &[f64]) -> Result<(), OcpError> {
        self.check_linear_term("Vx", false)?;
        check_output_count("ny", ny, NX, NU, vx.len())?;
        check_len("Vx", None, ny * NX, vx)?;
        check_len("Vu", None, ny * NU, vu)?;
        check_len("W", None, ny * ny, w)?;
        check_finite("Vx", None, vx)?;
        check_finite("Vu", None, vu)?;
        check_finite("W", None, w)?;
        let w = DMatrix::from_column_slice(ny, ny, w);
        check_weight("W", &w)?;
        if ny != self.dims.ny {
            self.yref = vec![DVector::zeros(ny); self.dims.horizon];
            self.dims.ny = ny;
        }
        self.vx = DMatrix::from_column_slice(ny, NX, vx);
        self.vu = DMatrix::from_column_slice(ny, NU, vu);
        self.w = vec![w; self.dims.horizon];
        self.refresh_cost();
        Ok(())
    }

    /// Sets the terminal cost `y_e = Vx_e x_N` (ny_e × NX) and `W_e`.
    ///
    /// # Errors
    /// As [`Ocp::set_stage_cost`].
    pub fn set_terminal_cost(&mut self, ny_e: usize, vx_e: &[f64], w_e: &[f64]) -> Result<(), OcpError> {
        self.check_linear_term("Vx_e", true)?;
        check_output_count("ny_e", ny_e, NX, NU, vx_e.len())?;
        check_len("Vx_e", None, ny_e * NX, vx_e)?;
        check_len("W_e", None, ny_e * ny_e, w_e)?;
        check_finite("Vx_e", None, vx_e)?;
        check_finite("W_e", None, w_e)?;
        let w_e = DMatrix::from_column_slice(ny_e, ny_e, w_e);
        check_weight("W_e", &w_e)?;
        if ny_e != self.dims.ny_e {
            self.yref_e = DVector::zeros(ny_e);
            self.dims.ny_e = ny_e;
        }
        self.vx_e = DMatrix::from_column_slice(ny_e, NX, vx_e);
        self.w_e = w_e;
        self.refresh_cost();
        Ok(())
    }

    /// Sets the stage weight of every stage to `diag(w_diag)`, keeping `Vx`, `Vu`.
    ///
    /// # Errors
    /// Wrong length, non-finite or negative weights.
    pub fn set_weight_diag(&mut self, w_diag: &[f64]) -> Result<(), OcpError> {
        check_len("W_diag", None, self.dims.ny, w_diag)?;
        check_finite("W_diag", None, w_diag)?;
        check_nonnegative("W_diag", w_diag)?;
        let w = DMatrix::from_diagonal(&DVector::from_column_slice(w_diag));
        self.w = vec![w; self.dims.horizon];
        self.refresh_cost();
        Ok(())
    }

    /// Sets the weight of stage `k` (k < N) alone to `diag(w_diag)`, e.g. to
    /// weigh the end of the horizon more.
    ///
    /// # Errors
    /// Stage, length, non-finite or negative weights.
    pub fn set_stage_weight_diag(&mut self, k: usize, w_diag: &[f64]) -> Result<(), OcpError> {
        self.check_stage("W_diag", k, self.dims.horizon - 1)?;
        check_len("W_diag", Some(k), self.dims.ny, w_diag)?;
        check_finite("W_diag", Some(k), w_diag)?;
        check_nonnegative("W_diag", w_diag)?;
        self.w[k] = DMatrix::from_diagonal(&DVector::from_column_slice(w_diag));
        self.refresh_stage(k);
        Ok(())
    }

    /// Sets the terminal weight to `diag(w_e_diag)`, keeping `Vx_e`.
    ///
    /// # Errors
    /// Wrong length, non-finite or negative weights.
    pub fn set_terminal_weight_diag(&mut self, w_e_diag: &[f64]) -> Result<(), OcpError> {
        check_len("W_e_diag", None, self.dims.ny_e, w_e_diag)?;
        check_finite("W_e_diag", None, w_e_diag)?;
        check_nonnegative("W_e_diag", w_e_diag)?;
        self.w_e = DMatrix::from_diagonal(&DVector::from_column_slice(w_e_diag));
        self.refresh_cost();
        Ok(())
    }

    /// The index of the declared cost's output `name` (terminal: of its
    /// terminal residual).
    fn output_index(&self, name: &str, terminal: bool) -> Result<usize, OcpError> {
        let what = if terminal { "terminal cost output" } else { "cost output" };
        let names = match self.cost_def {
            Some(d) if d.kind == CostKind::LeastSquares => {
                if terminal {
                    d.outputs_e
                } else {
                    d.outputs
                }
            }
            _ => &[],
        };
        let rows = if terminal { self.dims.ny_e } else { self.dims.ny };
        if names.len() != rows {
            return Err(OcpError::UnknownName { what, name: name.into(), known: Vec::new() });
        }
        names.iter().position(|n| *n == name).ok_or_else(|| OcpError::UnknownName {
            what,
            name: name.into(),
            known: names.to_vec(),
        })
    }

    /// Sets the weight of the declared least-squares cost's output `name`
    /// (its diagonal entry of `W`) at stage `k` (k < N).
    ///
    /// # Errors
    /// [`OcpError::UnknownName`] for a name that is no output of the OCP's
    /// declared cost (or without one), [`OcpError::Stage`] beyond N − 1,
    /// a non-finite or negative weight.
    pub fn set_stage_weight(&mut self, k: usize, name: &str, w: f64) -> Result<(), OcpError> {
        let i = self.output_index(name, false)?;
        self.check_stage("W", k, self.dims.horizon - 1)?;
        check_finite("W", Some(k), &[w])?;
        check_nonnegative("W", &[w])?;
        self.w[k][(i, i)] = w;
        self.refresh_stage(k);
        Ok(())
    }

    /// [`Ocp::set_stage_weight`] on every stage.
    ///
    /// # Errors
    /// As [`Ocp::set_stage_weight`].
    pub fn set_weight(&mut self, name: &str, w: f64) -> Result<(), OcpError> {
        for k in 0..self.dims.horizon {
            self.set_stage_weight(k, name, w)?;
        }
        Ok(())
    }

    /// Sets the weight of the declared terminal residual's output `name`
    /// (its diagonal entry of `W_e`).
    ///
    /// # Errors
    /// As [`Ocp::set_stage_weight`].
    pub fn set_terminal_weight(&mut self, name: &str, w: f64) -> Result<(), OcpError> {
        let i = self.output_index(name, true)?;
        check_finite("W_e", None, &[w])?;
        check_nonnegative("W_e", &[w])?;
        self.w_e[(i, i)] = w;
        self.refresh_cost();
        Ok(())
    }

    /// Sets the reference of stage `k` (k < N), length ny.
    ///
    /// # Errors
    /// Stage, length or finiteness errors.
    pub fn set_yref(&mut self, k: usize, yref: &[f64]) -> Result<(), OcpError> {
        self.check_stage("yref", k, self.dims.horizon - 1)?;
        check_len("yref", Some(k), self.dims.ny, yref)?;
        check_finite("yref", Some(k), yref)?;
        self.yref[k].copy_from_slice(yref);
        self.grad_ref[k] = self.reference_gradient(k);
        Ok(())
    }

    /// Sets the terminal reference, length ny_e.
    ///
    /// # Errors
    /// Length or finiteness errors.
    pub fn set_yref_e(&mut self, yref_e: &[f64]) -> Result<(), OcpError> {
        check_len("yref_e", None, self.dims.ny_e, yref_e)?;
        check_finite("yref_e", None, yref_e)?;
        self.yref_e.copy_from_slice(yref_e);
        self.grad_ref_e = self.terminal_reference_gradient();
        Ok(())
    }

    /// Sets the model parameters of stage `k` (k < N).
    ///
    /// # Errors
    /// Stage, length or finiteness errors.
    pub fn set_parameters(&mut self, k: usize, params: &[f64]) -> Result<(), OcpError> {
        self.check_stage("parameters", k, self.dims.horizon - 1)?;
        check_len("parameters", Some(k), NP, params)?;
        check_finite("parameters", Some(k), params)?;
        self.params[k].copy_from_slice(params);
        Ok(())
    }

    /// Sets the same parameters on every stage.
    ///
    /// # Errors
    /// As [`Ocp::set_parameters`].
    pub fn set_all_parameters(&mut self, params: &[f64]) -> Result<(), OcpError> {
        check_len("parameters", None, NP, params)?;
        check_finite("parameters", None, params)?;
        self.params.iter_mut().for_each(|p| p.copy_from_slice(params));
        Ok(())
    }

    /// Sets the initial state x̂ (the constraint `x_0 = x̂`).
    ///
    /// # Errors
    /// Length or finiteness errors.
    pub fn set_x0(&mut self, x0: &[f64]) -> Result<(), OcpError> {
        check_len("x0", None, NX, x0)?;
        check_finite("x0", None, x0)?;
        self.x0.copy_from_slice(x0);
        Ok(())
    }

    /// Sets the input bounds of stage `k` (infinite entries mean no bound).
    ///
    /// # Errors
    /// Stage, length, NaN or `lbu > ubu` errors.
    pub fn set_input_bounds(&mut self, k: usize, lbu: &[f64], ubu: &[f64]) -> Result<(), OcpError> {
        self.check_stage("lbu", k, self.dims.horizon - 1)?;
        check_len("lbu", Some(k), NU, lbu)?;
        check_len("ubu", Some(k), NU, ubu)?;
        check_bounds("lbu/ubu", Some(k), lbu, ubu)?;
        self.lbu[k].copy_from_slice(lbu);
        self.ubu[k].copy_from_slice(ubu);
        Ok(())
    }

    /// Sets the same input bounds on every stage.
    ///
    /// # Errors
    /// As [`Ocp::set_input_bounds`].
    pub fn set_all_input_bounds(&mut self, lbu: &[f64], ubu: &[f64]) -> Result<(), OcpError> {
        for k in 0..self.dims.horizon {
            self.set_input_bounds(k, lbu, ubu)?;
        }
        Ok(())
    }

    /// Sets the bounds on `x_k[idxbx]` for stage `k` in 1..=N.
    ///
    /// # Errors
    /// Stage, length, NaN or `lbx > ubx` errors.
    pub fn set_state_bounds(&mut self, k: usize, lbx: &[f64], ubx: &[f64]) -> Result<(), OcpError> {
        self.check_stage("lbx", k, self.dims.horizon)?;
        if k == 0 {
            return Err(OcpError::Invalid {
                field: "lbx",
                reason: "stage 0 is fixed by x0; bound stages 1..=N".into(),
            });
        }
        let nbx = self.dims.idxbx.len();
        check_len("lbx", Some(k), nbx, lbx)?;
        check_len("ubx", Some(k), nbx, ubx)?;
        check_bounds("lbx/ubx", Some(k), lbx, ubx)?;
        self.lbx[k].copy_from_slice(lbx);
        self.ubx[k].copy_from_slice(ubx);
        Ok(())
    }

    /// Sets the general constraint matrices `C` (ng × NX) and `D` (ng × NU),
    /// column-major, shared by all stages.
    ///
    /// # Errors
    /// Shape or finiteness errors.
    pub fn set_general_constraints(&mut self, c: &[f64], d: &[f64]) -> Result<(), OcpError> {
        let ng = self.dims.ng;
        check_len("C", None, ng * NX, c)?;
        check_len("D", None, ng * NU, d)?;
        check_finite("C", None, c)?;
        check_finite("D", None, d)?;
        self.C = DMatrix::from_column_slice(ng, NX, c);
        self.D = DMatrix::from_column_slice(ng, NU, d);
        Ok(())
    }

    /// Sets the bounds of the general constraints at stage `k` (k < N).
    ///
    /// # Errors
    /// Stage, length, NaN or `lg > ug` errors.
    pub fn set_general_bounds(&mut self, k: usize, lg: &[f64], ug: &[f64]) -> Result<(), OcpError> {
        self.check_stage("lg", k, self.dims.horizon - 1)?;
        check_len("lg", Some(k), self.dims.ng, lg)?;
        check_len("ug", Some(k), self.dims.ng, ug)?;
        check_bounds("lg/ug", Some(k), lg, ug)?;
        self.lg[k].copy_from_slice(lg);
        self.ug[k].copy_from_slice(ug);
        Ok(())
    }

    /// Initial state x̂.
    #[must_use]
    pub fn x0(&self) -> &SVector<f64, NX> {
        &self.x0
    }

    /// Parameters of stage `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N − 1 ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn parameters(&self, k: usize) -> &SVector<f64, NP> {
        &self.params[k]
    }

    /// Stage reference `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N − 1 ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn yref(&self, k: usize) -> &DVector<f64> {
        &self.yref[k]
    }

    /// Terminal reference.
    #[must_use]
    pub fn yref_e(&self) -> &DVector<f64> {
        &self.yref_e
    }

    /// Input bounds of stage `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N − 1 ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn input_bounds(&self, k: usize) -> (&SVector<f64, NU>, &SVector<f64, NU>) {
        (&self.lbu[k], &self.ubu[k])
    }

    /// State bounds of stage `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn state_bounds(&self, k: usize) -> (&DVector<f64>, &DVector<f64>) {
        (&self.lbx[k], &self.ubx[k])
    }

    /// General constraint data: `(C, D)`.
    #[must_use]
    pub fn general_constraints(&self) -> (&DMatrix<f64>, &DMatrix<f64>) {
        (&self.C, &self.D)
    }

    /// General bounds of stage `k`.
    ///
    /// # Panics
    /// If `k` is beyond stage N − 1 ([`Ocp::horizon`] is N).
    #[must_use]
    pub fn general_bounds(&self, k: usize) -> (&DVector<f64>, &DVector<f64>) {
        (&self.lg[k], &self.ug[k])
    }

    /// The Gauss-Newton Hessian blocks of stage `k` (constant for a linear
    /// least-squares cost).
    ///
    /// # Panics
    /// If `k >= N`.
    #[must_use]
    pub fn cost_blocks(&self, k: usize) -> &CostBlocks<NX, NU> {
        &self.hess[k]
    }

    /// The terminal block `Vx_e' We Vx_e`.
    #[must_use]
    pub fn terminal_cost_block(&self) -> &SMatrix<f64, NX, NX> {
        &self.hess_e
    }

    /// Cost gradient at stage `k` (k < N): `(Q x + S' u − gx_ref, S x + R u − gu_ref)`.
    ///
    /// # Panics
    /// If `k >= N`.
    #[must_use]
    pub fn stage_gradient(
        &self,
        k: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
    ) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let h = &self.hess[k];
        let (gx, gu) = &self.grad_ref[k];
        (h.Q * x + h.S.transpose() * u - gx, h.S * x + h.R * u - gu)
    }

    /// Terminal cost gradient.
    #[must_use]
    pub fn terminal_gradient(&self, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.hess_e * x - self.grad_ref_e
    }

    /// The objective in acados' convention at a trajectory, with the price
    /// of the soft rows' violations. A declared nonlinear cost needs the
    /// model's kernels: its value is NaN here, see [`crate::sqp::Solver::cost`].
    ///
    /// Allocates two small work vectors per call; [`Ocp::cost_with`] reuses
    /// them.
    ///
    /// # Panics
    /// If `xs` has fewer than N + 1 or `us` fewer than N entries (the
    /// solver's own trajectories always have them).
    #[must_use]
    pub fn cost(&self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>]) -> f64 {
        self.cost_with(xs, us, &mut CostScratch::default())
    }

    /// Work vectors for [`Ocp::cost_with`], sized for the current output
    /// dimensions.
    #[must_use]
    pub fn cost_scratch(&self) -> CostScratch {
        let pair = |n: usize| (DVector::zeros(n), DVector::zeros(n));
        CostScratch { stage: pair(self.dims.ny), terminal: pair(self.dims.ny_e) }
    }

    /// [`Ocp::cost`] with caller-owned work vectors: allocation-free once
    /// they have the output dimensions.
    ///
    /// # Panics
    /// As [`Ocp::cost`].
    #[must_use]
    pub fn cost_with(&self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>], scratch: &mut CostScratch) -> f64 {
        if !self.cost_is_linear() {
            return f64::NAN;
        }
        self.linear_cost_with(xs, us, scratch)
    }

    /// The linear least-squares terms and the soft price (everything but a
    /// declared cost's nonlinear terms, which are zero here).
    pub(crate) fn linear_cost_with(
        &self,
        xs: &[SVector<f64, NX>],
        us: &[SVector<f64, NU>],
        scratch: &mut CostScratch,
    ) -> f64 {
        // y = vx x + vu u − yref, then y'W y.
        fn weighted_square(
            (y, wy): &mut (DVector<f64>, DVector<f64>),
            len: usize,
            fill: impl FnOnce(&mut DVector<f64>),
            w: &DMatrix<f64>,
        ) -> f64 {
            if y.len() != len {
                *y = DVector::zeros(len);
                *wy = DVector::zeros(len);
            }
            fill(y);
            wy.gemv(1.0, w, y, 0.0);
            y.dot(wy)
        }
        let stage_linear = self.cost_def.is_none_or(|d| d.stage_is_linear());
        let terminal_linear = self.cost_def.is_none_or(|d| d.terminal_is_linear());
        let mut total = 0.0;
        for k in 0..self.dims.horizon {
            if stage_linear {
                let fill = |y: &mut DVector<f64>| {
                    y.copy_from(&self.yref[k]);
                    y.gemv(1.0, &self.vx, &xs[k], -1.0);
                    y.gemv(1.0, &self.vu, &us[k], 1.0);
                };
                total += 0.5 * self.dims.steps[k] * weighted_square(&mut scratch.stage, self.dims.ny, fill, &self.w[k]);
            }
            total += self.soft_cost(k, &xs[k], Some(&us[k])).0;
        }
        total += self.soft_cost(self.dims.horizon, &xs[self.dims.horizon], None).0;
        if !terminal_linear {
            return total;
        }
        let fill = |y: &mut DVector<f64>| {
            y.copy_from(&self.yref_e);
            y.gemv(1.0, &self.vx_e, &xs[self.dims.horizon], -1.0);
        };
        total + 0.5 * weighted_square(&mut scratch.terminal, self.dims.ny_e, fill, &self.w_e)
    }

    fn refresh_cost(&mut self) {
        for k in 0..self.dims.horizon {
            self.refresh_stage(k);
        }
        let q_e = self.vx_e.transpose() * &self.w_e * &self.vx_e;
        self.hess_e.copy_from(&q_e);
        self.ref_map_e = self.vx_e.transpose() * &self.w_e;
        self.grad_ref_e = self.terminal_reference_gradient();
    }

    /// The Gauss-Newton blocks and reference maps of stage `k` from its weight.
    fn refresh_stage(&mut self, k: usize) {
        let (h, w) = (self.dims.steps[k], &self.w[k]);
        let wvx = w * &self.vx;
        let wvu = w * &self.vu;
        let blocks = &mut self.hess[k];
        blocks.Q.copy_from(&(self.vx.transpose() * &wvx * h));
        blocks.S.copy_from(&(self.vu.transpose() * &wvx * h));
        blocks.R.copy_from(&(self.vu.transpose() * &wvu * h));
        self.ref_map_x[k] = self.vx.transpose() * w * h;
        self.ref_map_u[k] = self.vu.transpose() * w * h;
        self.grad_ref[k] = self.reference_gradient(k);
    }

    /// `(h Vx' W yref_k, h Vu' W yref_k)` with the precomputed maps; no allocation.
    fn reference_gradient(&self, k: usize) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let yref = &self.yref[k];
        let mut gx = SVector::<f64, NX>::zeros();
        let mut gu = SVector::<f64, NU>::zeros();
        for (j, &y) in yref.iter().enumerate() {
            for i in 0..NX {
                gx[i] += self.ref_map_x[k][(i, j)] * y;
            }
            for i in 0..NU {
                gu[i] += self.ref_map_u[k][(i, j)] * y;
            }
        }
        (gx, gu)
    }

    fn terminal_reference_gradient(&self) -> SVector<f64, NX> {
        let mut g = SVector::<f64, NX>::zeros();
        for (j, &y) in self.yref_e.iter().enumerate() {
            for i in 0..NX {
                g[i] += self.ref_map_e[(i, j)] * y;
            }
        }
        g
    }
}

/// Whether a path-constraint row is imposed by default at stage `k` of `n`.
fn active(k: usize, n: usize, row: &ConstraintRow) -> bool {
    (k > 0 || row.initial) && (k < n || row.terminal)
}

/// A declared row by kind and index within it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Declared {
    /// General row `g` (a linear row).
    Linear(usize),
    /// Path-constraint (kernel) row `i`.
    Kernel(usize),
    /// State bound `b` (position in `idxbx`).
    State(usize),
    /// Input `j`.
    Input(usize),
}

fn check_nonnegative(field: &'static str, values: &[f64]) -> Result<(), OcpError> {
    match values.iter().position(|&v| v < 0.0) {
        None => Ok(()),
        Some(i) => Err(OcpError::Invalid { field, reason: format!("entry {i} is {} < 0", values[i]) }),
    }
}

fn check_weight(field: &'static str, w: &DMatrix<f64>) -> Result<(), OcpError> {
    let scale = w.amax().max(1.0);
    if (w - w.transpose()).amax() > 1e-12 * scale {
        return Err(OcpError::Invalid { field, reason: "must be symmetric".into() });
    }
    let min_eig = w.clone().symmetric_eigenvalues().min();
    if min_eig < -1e-12 * scale {
        return Err(OcpError::Invalid {
            field,
            reason: format!("must be positive semidefinite (eigenvalue {min_eig})"),
        });
    }
    Ok(())
}
