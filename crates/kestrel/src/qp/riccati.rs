//! A primal-dual interior-point method for the OCP-structured QP whose Newton
//! systems are solved by a Riccati recursion over the stages.
//!
//! Every inequality `lb ≤ c'z ≤ ub` of a stage (input boxes, state boxes,
//! general rows) gets slacks `t_l = c'z − lb`, `t_u = ub − c'z` and
//! multipliers `λ_l, λ_u ≥ 0`. Eliminating slacks and multipliers from the
//! Newton system leaves an equality-constrained LQR whose Hessian is the
//! stage Hessian plus `c diag(λ/t) c'`, solved by one backward Riccati
//! factorisation and one forward roll-out: O(N (nx + nu)³) per iteration.
//!
//! A soft side adds its penalised slack `s ≥ 0` (`t_l = c'z − lb + s_l`,
//! cost `z s + ½ Z s²`, multiplier `ν` of `s ≥ 0`). Its Newton equations are
//! scalar, so `s`, `ν` are eliminated row by row as well: the row's barrier
//! weight `w = λ/t` becomes `w (Z + ν/s) / (Z + ν/s + w)` (the series
//! connection of the row's barrier and the slack's curvature), and the
//! Riccati recursion keeps its size.
//! Mehrotra's predictor-corrector reuses the factorisation for both right-hand
//! sides. All memory is allocated in [`RiccatiQp::new`]; a solve allocates
//! nothing.
//!
//! What makes it fast in a control loop:
//! - Warm start from the previous solution (the step starts at zero, the
//!   multipliers carry over, lifted off the boundary), and a step fraction
//!   `max(τ, 1 − μ)` (kept below 1) that tends to 1 as the complementarity
//!   vanishes: with τ fixed at 0.995 the multipliers of inactive rows, which
//!   every step sends towards zero, would hold each residual to a 200-fold
//!   cut per iteration; with it a warm-started QP whose active set does not
//!   change converges in one iteration.
//! - Hot start ([`QpSolver::hot_start_next`]): when the next QP is the last
//!   one with a new `x0` (RTI feedback after a speculative solve in
//!   prepare), the solution is corrected by the response of the last Newton
//!   system to the change of `x0`, a forward roll-out through the stored
//!   Riccati gains with no factorisation, and accepted when the full
//!   convergence test passes.
//! - Products with `A` and `B` skip their structural zeros; the cost
//!   gradients are computed once per iteration; the first iteration of a
//!   warm start skips the products with the zero step.
#![allow(non_snake_case)]

use nalgebra::{DVector, SMatrix, SVector};

use super::{OcpQp, OcpQpSolution, QpDims, QpError, QpSolver, QpStats, SoftRow, check_block};
use crate::warm_start::{QpWarmStart, RiccatiWarmStart, WarmStartError, check_rows, copy_rows};

/// Settings of the Riccati interior-point engine.
#[derive(Debug, Clone, PartialEq)]
pub struct RiccatiSettings {
    /// Iteration limit.
    pub max_iter: usize,
    /// Tolerance on the stationarity residual (inf-norm).
    pub tol_stat: f64,
    /// Tolerance on the dynamics and inequality residuals (inf-norm).
    pub tol_eq: f64,
    /// Tolerance on the mean complementarity `t'λ / m`.
    pub tol_comp: f64,
    /// Fraction τ of the distance to the boundary a step may go (the
    /// fraction used is `max(τ, 1 − μ)`, at most `1 − 1e-10`).
    pub step_fraction: f64,
    /// Smallest initial slack.
    pub min_initial_slack: f64,
    /// Added to the diagonal of `R + B'PB` when it is not positive definite.
    pub regularization: f64,
    /// Start from the previous solution (multipliers, active set) when the
    /// previous solve succeeded.
    pub warm_start: bool,
    /// How far (relative) warm-started slacks and multipliers of input
    /// bounds are lifted off the boundary.
    pub warm_start_floor: f64,
    /// The smallest complementarity of a warm start on state bounds and
    /// general rows: a multiplier is lifted to at least `warm_start_mu / t`
    /// (its slack keeps the usual floor), a penalised slack to at least
    /// `warm_start_mu / ν` and its multiplier `ν` likewise. Lifting every
    /// multiplier by `warm_start_floor` times the largest one (which a soft
    /// row's L1 penalty sets) started far from the previous optimum: on the
    /// constrained benchmark 3-4 iterations per warm-started QP, 1 with
    /// this.
    pub warm_start_mu: f64,
}

impl RiccatiSettings {
    /// Checks every field: tolerances positive and finite, the step
    /// fraction in `(0, 1)`, the initial slack, regularisation and warm-start
    /// floor positive and finite, at least one iteration.
    ///
    /// # Errors
    /// A message naming the field and the value.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("tol_stat", self.tol_stat),
            ("tol_eq", self.tol_eq),
            ("tol_comp", self.tol_comp),
            ("min_initial_slack", self.min_initial_slack),
            ("regularization", self.regularization),
            ("warm_start_floor", self.warm_start_floor),
            ("warm_start_mu", self.warm_start_mu),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("`{field}` must be positive and finite, got {value}"));
            }
        }
        if !(self.step_fraction > 0.0 && self.step_fraction < 1.0) {
            return Err(format!("`step_fraction` must be in (0, 1), got {}", self.step_fraction));
        }
        if self.warm_start_floor >= 1.0 {
            return Err(format!("`warm_start_floor` must be below 1, got {}", self.warm_start_floor));
        }
        if self.max_iter == 0 {
            return Err("`max_iter` must be at least 1".into());
        }
        Ok(())
    }

    /// Tolerances for closed-loop control: stationarity and primal residuals
    /// 1e-8 (HPIPM's BALANCE/SPEED use 1e-6 and 1e-8), complementarity 1e-10:
    /// at 1e-9 the circle's closed-loop x RMSE moved by 1.4 % against the
    /// Clarabel oracle, at 1e-10 it agrees to 0.01 %. The defaults stay
    /// stricter (1e-10, 1e-13) for the reference-vector and property tests.
    #[must_use]
    pub fn realtime() -> Self {
        Self { tol_stat: 1e-8, tol_eq: 1e-8, tol_comp: 1e-10, ..Self::default() }
    }
}

impl Default for RiccatiSettings {
    fn default() -> Self {
        Self {
            max_iter: 100,
            tol_stat: 1e-10,
            tol_eq: 1e-10,
            tol_comp: 1e-13,
            step_fraction: 0.995,
            min_initial_slack: 1e-2,
            regularization: 1e-10,
            warm_start: true,
            warm_start_floor: 1e-3,
            warm_start_mu: 1e-8,
        }
    }
}

/// Which compiled variant of the interior-point iteration a [`RiccatiQp`]
/// runs. Both compute the same iterates, rounded alike: the AVX2 variant is
/// the same code compiled for wider vector registers (4 doubles instead of
/// 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RiccatiKernel {
    /// The target's baseline instruction set (SSE2 on x86-64).
    Baseline,
    /// x86-64 with AVX2 and FMA, chosen at run time when the CPU has both.
    Avx2Fma,
}

impl RiccatiKernel {
    /// The environment variable that forces the baseline variant (value
    /// `baseline`), e.g. to measure it on a CPU with AVX2.
    pub const ENV: &'static str = "KESTREL_RICCATI_KERNEL";

    /// The fastest variant this CPU runs, unless [`Self::ENV`] is
    /// `baseline`.
    #[must_use]
    pub fn detect() -> Self {
        let forced_baseline = std::env::var_os(Self::ENV).is_some_and(|v| v == "baseline");
        if !forced_baseline && Self::Avx2Fma.is_available() { Self::Avx2Fma } else { Self::Baseline }
    }

    /// Whether this CPU can run the variant.
    #[must_use]
    pub fn is_available(self) -> bool {
        match self {
            Self::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2Fma => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2Fma => false,
        }
    }
}

/// What one inequality row of a stage constrains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Row {
    /// `u[j]`.
    Input(usize),
    /// `x[i]`, bound number `b` in `idxbx`.
    State(usize, usize),
    /// General row `g`: `C[g,:] x + D[g,:] u`.
    General(usize),
}

/// The interior-point state of one inequality row, kept together so that
/// the per-row loops walk one array (one bounds check per row, not one per
/// field). Soft fields (`s_*`, `nu_*` and their directions) stay 0 on hard
/// sides, so the hard formulas need no branch: `t_l = c'z − lb + s_l`.
#[derive(Debug, Clone)]
struct RowState {
    kind: Row,
    /// Position of the row in the stage's soft vectors, if it is soft.
    soft: Option<usize>,
    /// Whether the lower/upper side is soft (soft row, finite bound).
    soft_l: bool,
    soft_u: bool,
    /// Penalties: L2 `Z` and L1 `z` of each side.
    big_z_l: f64,
    big_z_u: f64,
    z_l: f64,
    z_u: f64,
    /// Penalised slacks and the multipliers of `s ≥ 0`.
    s_l: f64,
    s_u: f64,
    nu_l: f64,
    nu_u: f64,
    ds_l: f64,
    ds_u: f64,
    dnu_l: f64,
    dnu_u: f64,
    /// Slack stationarity `z + Z s − λ − ν`.
    rs_l: f64,
    rs_u: f64,
    /// Complementarity right-hand sides of `s ν`.
    rcs_l: f64,
    rcs_u: f64,
    /// As of the last factorisation: `ν/s`, the denominator
    /// `Z + ν/s + λ/t`, and the row's effective barrier weight.
    ws_l: f64,
    ws_u: f64,
    den_l: f64,
    den_u: f64,
    hess_l: f64,
    hess_u: f64,
    /// The part of the slack direction that does not depend on `c'dz`.
    a_l: f64,
    a_u: f64,
    lb: f64,
    ub: f64,
    has_lb: bool,
    has_ub: bool,
    /// Constraint value `c'z`.
    value: f64,
    t_l: f64,
    t_u: f64,
    lam_l: f64,
    lam_u: f64,
    /// Primal residuals `c'z − lb − t_l` and `ub − c'z − t_u`.
    r_l: f64,
    r_u: f64,
    /// Complementarity right-hand sides.
    rc_l: f64,
    rc_u: f64,
    dt_l: f64,
    dt_u: f64,
    dlam_l: f64,
    dlam_u: f64,
    /// `λ_l/t_l` and `λ_u/t_u` as of the last factorisation: the barrier's
    /// curvature. Directions use these rather than the current ratios, so
    /// a direction is an exact solve of one linear system even when the
    /// factorisation is reused at a later iterate (the hot start).
    weight_l: f64,
    weight_u: f64,
    /// Right-hand side that enters the gradient through `c`.
    grad: f64,
    /// The nonzero coefficients of a general row `[C D][g, :]` as (index
    /// into `[x; u]`, below `NX` for x; value), refreshed with the bounds
    /// at every solve; the capacity for all of `[x; u]` is reserved at
    /// construction. The rotor rows touch only u and the tilt row two
    /// quaternion components, so the dense products (`Q += w c c'` over
    /// all of x) were mostly multiplications by zero.
    coef: Vec<(usize, f64)>,
}

impl RowState {
    fn new(kind: Row, soft: Option<usize>, coef_width: usize) -> Self {
        Self {
            kind,
            soft,
            soft_l: false,
            soft_u: false,
            big_z_l: 0.0,
            big_z_u: 0.0,
            z_l: 0.0,
            z_u: 0.0,
            s_l: 0.0,
            s_u: 0.0,
            nu_l: 0.0,
            nu_u: 0.0,
            ds_l: 0.0,
            ds_u: 0.0,
            dnu_l: 0.0,
            dnu_u: 0.0,
            rs_l: 0.0,
            rs_u: 0.0,
            rcs_l: 0.0,
            rcs_u: 0.0,
            ws_l: 0.0,
            ws_u: 0.0,
            den_l: 0.0,
            den_u: 0.0,
            hess_l: 0.0,
            hess_u: 0.0,
            a_l: 0.0,
            a_u: 0.0,
            lb: 0.0,
            ub: 0.0,
            has_lb: false,
            has_ub: false,
            value: 0.0,
            t_l: 0.0,
            t_u: 0.0,
            lam_l: 0.0,
            lam_u: 0.0,
            r_l: 0.0,
            r_u: 0.0,
            rc_l: 0.0,
            rc_u: 0.0,
            dt_l: 0.0,
            dt_u: 0.0,
            dlam_l: 0.0,
            dlam_u: 0.0,
            weight_l: 0.0,
            weight_u: 0.0,
            grad: 0.0,
            coef: Vec::with_capacity(if matches!(kind, Row::General(_)) { coef_width } else { 0 }),
        }
    }
}

/// The rows of one stage.
#[derive(Debug, Clone, Default)]
struct Rows {
    items: Vec<RowState>,
    /// Whether any row is soft: the soft parts of every loop run only then,
    /// so hard stages cost what they did before soft rows existed.
    has_soft: bool,
}

impl Rows {
    fn new(kind: Vec<Row>, soft: Vec<Option<usize>>, coef_width: usize) -> Self {
        Self {
            has_soft: soft.iter().any(Option::is_some),
            items: kind.into_iter().zip(soft).map(|(kind, soft)| RowState::new(kind, soft, coef_width)).collect(),
        }
    }

    fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether any row of the stage is soft.
    fn any_soft(&self) -> bool {
        self.has_soft
    }

    /// `value` of every row into `out`, which is cleared first.
    fn collect_into(&self, out: &mut Vec<f64>, value: impl Fn(&RowState) -> f64) {
        out.clear();
        out.extend(self.items.iter().map(value));
    }
}

/// The largest barrier weight `λ/t` in the Newton matrix: a slack that
/// reached zero would give an infinite weight; a huge finite one fixes the
/// row just as well. (Capping it far lower, at 1e12, leaves the Newton
/// directions too inexact to reach the default tolerances.)
const MAX_WEIGHT: f64 = 1e20;

/// The largest step fraction: `1 − μ` rounds to 1 for μ < 1e-16, and a
/// step all the way to the boundary leaves a zero slack (0/0 next).
const MAX_STEP_FRACTION: f64 = 1.0 - 1e-10;

/// `max` that keeps NaN (`f64::max` drops it, and a NaN residual must
/// never pass a tolerance test).
#[inline(always)]
fn max_nan(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() { f64::NAN } else { a.max(b) }
}

/// The largest absolute entry, NaN if there is one.
#[inline(always)]
fn amax_nan(values: &[f64]) -> f64 {
    values.iter().fold(0.0, |m, v| max_nan(m, v.abs()))
}

/// Residual norms of an iterate.
#[derive(Debug, Clone, Copy)]
struct Residuals {
    primal: f64,
    stat: f64,
    mu: f64,
    /// What the stationarity tolerance is relative to.
    stat_scale: f64,
}

/// Riccati factors of one stage.
#[derive(Debug, Clone)]
struct Factor<const NX: usize, const NU: usize> {
    P: SMatrix<f64, NX, NX>,
    p: SVector<f64, NX>,
    K: SMatrix<f64, NU, NX>,
    kff: SVector<f64, NU>,
    /// Cholesky factor of `R̃ + B'PB`.
    L: SMatrix<f64, NU, NU>,
    Rux: SMatrix<f64, NU, NX>,
    /// Modified gradients of the current right-hand side.
    gx: SVector<f64, NX>,
    gu: SVector<f64, NU>,
}

impl<const NX: usize, const NU: usize> Default for Factor<NX, NU> {
    fn default() -> Self {
        Self {
            P: SMatrix::zeros(),
            p: SVector::zeros(),
            K: SMatrix::zeros(),
            kff: SVector::zeros(),
            L: SMatrix::zeros(),
            Rux: SMatrix::zeros(),
            gx: SVector::zeros(),
            gu: SVector::zeros(),
        }
    }
}

/// The Riccati interior-point engine; see the module docs.
#[derive(Debug, Clone)]
pub struct RiccatiQp<const NX: usize, const NU: usize> {
    settings: RiccatiSettings,
    /// [`RiccatiSettings::validate`] of `settings`, once: the settings are
    /// fixed at construction, and every solve refuses invalid ones.
    settings_error: Option<String>,
    dims: QpDims,
    rows: Vec<Rows>,
    factors: Vec<Factor<NX, NU>>,
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    pi: Vec<SVector<f64, NX>>,
    dx: Vec<SVector<f64, NX>>,
    du: Vec<SVector<f64, NU>>,
    pi_new: Vec<SVector<f64, NX>>,
    /// Dynamics residuals `A x + B u + b − x_next`.
    r_dyn: Vec<SVector<f64, NX>>,
    /// Cost gradients `H z + g` at the iterate, per stage (state and input
    /// parts), shared by the residuals and both directions of an iteration.
    gx_cost: Vec<SVector<f64, NX>>,
    gu_cost: Vec<SVector<f64, NU>>,
    /// Nonzero patterns of `A` and `B` per stage, and `A'`, found once per
    /// QP (a hot start keeps the last QP's).
    a_pattern: Vec<Pattern>,
    b_pattern: Vec<Pattern>,
    a_t: Vec<SMatrix<f64, NX, NX>>,
    /// Scratch for `P A` and `P B` in the factorisation.
    pa: SMatrix<f64, NX, NX>,
    pb: SMatrix<f64, NX, NU>,
    pa_t: SMatrix<f64, NX, NX>,
    pb_t: SMatrix<f64, NU, NX>,
    /// Whether the state holds a solution to warm-start from.
    warm: bool,
    /// Whether the next QP is the last one with a new `x0` only.
    hot: bool,
    /// Whether `factors` and the row weights hold a factorisation of the
    /// current QP (kept after a solve for the hot start).
    factorized: bool,
    /// The largest barrier weight of the last factorisation, or infinity if
    /// it had to be regularised: how far the hot start may trust the
    /// exactness of its response (see [`Self::hot_step`]).
    factor_weight: f64,
    /// The residuals of the solution last accepted, which a hot start's
    /// response keeps up to round-off.
    accepted: Option<Residuals>,
    /// Factorisations in the current solve.
    factorizations: usize,
    /// Whether the primal iterate is all zeros (a warm start's first
    /// iteration), so the products with it can be skipped.
    primal_zero: bool,
    /// The compiled variant that [`QpSolver::solve`] runs, chosen once at
    /// construction (no per-call detection).
    kernel: RiccatiKernel,
}

/// Cholesky factorisation in place of a small SPD matrix; `false` if not PD.
#[inline(always)]
fn cholesky_in_place<const N: usize>(m: &mut SMatrix<f64, N, N>) -> bool {
    for j in 0..N {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        m[(j, j)] = d;
        for i in j + 1..N {
            let mut s = m[(i, j)];
            for k in 0..j {
                s -= m[(i, k)] * m[(j, k)];
            }
            m[(i, j)] = s / d;
        }
        for i in 0..j {
            m[(i, j)] = 0.0;
        }
    }
    true
}

/// `c + a b`, fused (one rounding) with `FMA`.
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { c + a * b }
}

/// The nonzero pattern of a `K × N` matrix, column by column, as bit
/// masks: bit `k % 64` of word `j * words + k / 64` is set when entry
/// `(k, j)` is nonzero. Found once per QP, so the factorisation's products
/// with `A` and `B` (most of the quadrotor's RK4 sensitivity is zero) skip
/// the zeros without testing every entry. Masks rather than index lists:
/// for a column of at most 64 rows the scan compiles to vector compares
/// (about 1.7 instructions per entry against 5 with a branch per entry).
#[derive(Debug, Clone, Default)]
struct Pattern {
    masks: Vec<u64>,
}

/// Mask words per column of a `K`-row matrix.
const fn mask_words<const K: usize>() -> usize {
    if K == 0 { 1 } else { K.div_ceil(64) }
}

impl Pattern {
    fn new<const K: usize, const N: usize>() -> Self {
        Self { masks: vec![0; mask_words::<K>() * N] }
    }

    /// The masks of column `j` of a `K`-row matrix (`⌈K / 64⌉` words, a
    /// length known at compile time).
    #[inline(always)]
    fn column<const K: usize>(&self, j: usize) -> &[u64] {
        let words = mask_words::<K>();
        &self.masks[j * words..(j + 1) * words]
    }

    #[inline(always)]
    fn find<const K: usize, const N: usize>(&mut self, b: &SMatrix<f64, K, N>) {
        for (column, masks) in b.data.0.iter().zip(self.masks.chunks_exact_mut(mask_words::<K>())) {
            if K <= 64 {
                masks[0] = nonzero_mask(column);
            } else {
                for (mask, part) in masks.iter_mut().zip(column.chunks(64)) {
                    *mask = nonzero_mask(part);
                }
            }
        }
    }
}

/// Bit `k` set where `values[k] != 0` (at most 64 values).
#[inline(always)]
fn nonzero_mask(values: &[f64]) -> u64 {
    values.iter().enumerate().fold(0, |mask, (k, &v)| mask | (u64::from(v != 0.0) << k))
}

/// `c = a b` (or `c += a b` with `accumulate`), skipping the zeros of `b`
/// (given by `pattern`). Column-major loops over contiguous columns of `a`,
/// accumulated in registers, so the inner loop vectorises.
#[inline(always)]
fn gemm_pattern<const FMA: bool, const M: usize, const K: usize, const N: usize>(
    c: &mut SMatrix<f64, M, N>,
    a: &SMatrix<f64, M, K>,
    b: &SMatrix<f64, K, N>,
    pattern: &Pattern,
    accumulate: bool,
) {
    // Columns as arrays, and rows clamped below `K` (which they are), so
    // that the inner loops carry no bounds checks.
    let (c, a, b) = (&mut c.data.0, &a.data.0, &b.data.0);
    for (j, (cj, bj)) in c.iter_mut().zip(b).enumerate() {
        let mut acc = if accumulate { *cj } else { [0.0f64; M] };
        for (w, &mask) in pattern.column::<K>(j).iter().enumerate() {
            // The set bits in increasing order: the rows of the nonzeros.
            let mut rest = mask;
            while rest != 0 {
                let k = (64 * w + rest.trailing_zeros() as usize).min(K - 1);
                rest &= rest - 1;
                let bkj = bj[k];
                for (acc, a) in acc.iter_mut().zip(&a[k]) {
                    *acc = madd::<FMA>(*a, bkj, *acc);
                }
            }
        }
        *cj = acc;
    }
}

/// `y += a x`, column by column (contiguous columns: the inner loop
/// vectorises, unlike nalgebra's product, which is not inlined here).
#[inline(always)]
fn gemv_acc<const FMA: bool, const M: usize, const N: usize>(
    y: &mut SVector<f64, M>,
    a: &SMatrix<f64, M, N>,
    x: &SVector<f64, N>,
) {
    let a = a.as_slice();
    let y = y.as_mut_slice();
    for j in 0..N {
        let xj = x[j];
        for (y, a) in y.iter_mut().zip(&a[j * M..(j + 1) * M]) {
            *y = madd::<FMA>(*a, xj, *y);
        }
    }
}

/// `y += a' x`: dot products with the columns of `a`.
#[inline(always)]
fn gemv_tr_acc<const FMA: bool, const M: usize, const N: usize>(
    y: &mut SVector<f64, N>,
    a: &SMatrix<f64, M, N>,
    x: &SVector<f64, M>,
) {
    let a = a.as_slice();
    for j in 0..N {
        let mut s = 0.0;
        for (a, x) in a[j * M..(j + 1) * M].iter().zip(x.iter()) {
            s = madd::<FMA>(*a, *x, s);
        }
        y[j] += s;
    }
}

/// `out = m'`; inlined (nalgebra's `tr_copy_from` is a call per matrix).
#[inline(always)]
fn transpose_into<const R: usize, const C: usize>(out: &mut SMatrix<f64, C, R>, m: &SMatrix<f64, R, C>) {
    for (j, column) in m.data.0.iter().enumerate() {
        for (i, &value) in column.iter().enumerate() {
            out.data.0[i][j] = value;
        }
    }
}

/// `p -= v' v` with the sums of nalgebra's `p.gemm_tr(-1.0, v, v, 1.0)`
/// (for up to seven rows; four are summed pairwise, others in order), so
/// the results are the same, but inlined, so that it compiles with the
/// caller's vector width, and vectorised along the columns of `p`.
#[inline(always)]
fn subtract_gram<const R: usize, const C: usize>(p: &mut SMatrix<f64, C, C>, v: &SMatrix<f64, R, C>) {
    // Rows of `v`, contiguous.
    let mut rows = [[0.0f64; C]; R];
    for (j, column) in v.data.0.iter().enumerate() {
        for (row, &value) in rows.iter_mut().zip(column) {
            row[j] = value;
        }
    }
    for (column, scale) in p.data.0.iter_mut().zip(&v.data.0) {
        let mut dot = [0.0f64; C];
        if R == 4 {
            for (i, d) in dot.iter_mut().enumerate() {
                *d = (rows[0][i] * scale[0] + rows[2][i] * scale[2]) + (rows[1][i] * scale[1] + rows[3][i] * scale[3]);
            }
        } else {
            for (row, &s) in rows.iter().zip(scale) {
                for (d, &x) in dot.iter_mut().zip(row) {
                    *d += x * s;
                }
            }
        }
        for (entry, d) in column.iter_mut().zip(dot) {
            *entry -= d;
        }
    }
}

/// Solves `L Y = B` for `Y` in place, `L` lower triangular.
#[inline(always)]
fn forward_substitute<const N: usize, const C: usize>(l: &SMatrix<f64, N, N>, b: &mut SMatrix<f64, N, C>) {
    for c in 0..C {
        for i in 0..N {
            let mut s = b[(i, c)];
            for k in 0..i {
                s -= l[(i, k)] * b[(k, c)];
            }
            b[(i, c)] = s / l[(i, i)];
        }
    }
}

/// Solves `L' X = Y` for `X` in place, `L` lower triangular.
#[inline(always)]
fn backward_substitute<const N: usize, const C: usize>(l: &SMatrix<f64, N, N>, b: &mut SMatrix<f64, N, C>) {
    for c in 0..C {
        for i in (0..N).rev() {
            let mut s = b[(i, c)];
            for k in i + 1..N {
                s -= l[(k, i)] * b[(k, c)];
            }
            b[(i, c)] = s / l[(i, i)];
        }
    }
}

/// Solves `L L' X = B` for `X` in place.
#[inline(always)]
fn cholesky_solve<const N: usize, const C: usize>(l: &SMatrix<f64, N, N>, b: &mut SMatrix<f64, N, C>) {
    forward_substitute(l, b);
    backward_substitute(l, b);
}

impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// An engine for QPs of dimensions `dims`; allocates all its memory.
    #[must_use]
    pub fn new(dims: QpDims, settings: RiccatiSettings) -> Self {
        let n = dims.n;
        let rows: Vec<Rows> = (0..=n)
            .map(|k| {
                let mut kind = Vec::new();
                if k < n {
                    kind.extend((0..NU).map(Row::Input));
                }
                if k > 0 {
                    kind.extend(dims.idxbx.iter().enumerate().map(|(b, &i)| Row::State(i, b)));
                }
                kind.extend((0..dims.general_rows(k)).map(Row::General));
                let mut soft = vec![None; kind.len()];
                for (position, row) in dims.soft_rows(k).enumerate() {
                    let matches = |kind: &Row| match (row, *kind) {
                        (SoftRow::Input(a), Row::Input(b)) | (SoftRow::General(a), Row::General(b)) => a == b,
                        (SoftRow::State(a), Row::State(_, b)) => a == b,
                        _ => false,
                    };
                    // Indices out of range are refused by `check_shapes`
                    // before any solve; here they simply match no row.
                    if let Some(r) = kind.iter().position(matches) {
                        soft[r] = Some(position);
                    }
                }
                Rows::new(kind, soft, NX + NU)
            })
            .collect();
        Self {
            settings_error: settings.validate().err(),
            settings,
            rows,
            factors: vec![Factor::default(); n + 1],
            x: vec![SVector::zeros(); n + 1],
            u: vec![SVector::zeros(); n],
            pi: vec![SVector::zeros(); n],
            dx: vec![SVector::zeros(); n + 1],
            du: vec![SVector::zeros(); n],
            pi_new: vec![SVector::zeros(); n],
            r_dyn: vec![SVector::zeros(); n],
            gx_cost: vec![SVector::zeros(); n + 1],
            gu_cost: vec![SVector::zeros(); n],
            a_pattern: vec![Pattern::new::<NX, NX>(); n],
            b_pattern: vec![Pattern::new::<NX, NU>(); n],
            a_t: vec![SMatrix::zeros(); n],
            pa: SMatrix::zeros(),
            pb: SMatrix::zeros(),
            pa_t: SMatrix::zeros(),
            pb_t: SMatrix::zeros(),
            warm: false,
            hot: false,
            factorized: false,
            factor_weight: f64::INFINITY,
            accepted: None,
            factorizations: 0,
            primal_zero: false,
            kernel: RiccatiKernel::detect(),
            dims,
        }
    }

    /// The compiled variant the solves run ([`RiccatiKernel::detect`] at
    /// construction).
    #[must_use]
    pub fn kernel(&self) -> RiccatiKernel {
        self.kernel
    }

    /// Runs the solves with `kernel` instead of the detected one.
    ///
    /// # Errors
    /// [`QpError::Setup`] when this CPU cannot run `kernel`.
    pub fn set_kernel(&mut self, kernel: RiccatiKernel) -> Result<(), QpError> {
        if !kernel.is_available() {
            return Err(QpError::Setup(format!("this CPU cannot run the {kernel:?} Riccati kernel")));
        }
        self.kernel = kernel;
        Ok(())
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &RiccatiSettings {
        &self.settings
    }

    /// Bounds and penalties of every row (shapes checked by the caller),
    /// and with `coefficients` the nonzeros of the general rows (a hot
    /// start's QP has the last one's rows).
    #[inline(always)]
    fn load_bounds(&mut self, qp: &OcpQp<NX, NU>, coefficients: bool) {
        for (k, rows) in self.rows.iter_mut().enumerate() {
            for row in rows.items.iter_mut() {
                let (lb, ub) = match row.kind {
                    Row::Input(j) => (qp.lbu[k][j], qp.ubu[k][j]),
                    Row::State(_, b) => (qp.lbx[k][b], qp.ubx[k][b]),
                    Row::General(g) => (qp.lg[k][g], qp.ug[k][g]),
                };
                row.lb = lb;
                row.ub = ub;
                row.has_lb = lb.is_finite();
                row.has_ub = ub.is_finite();
                if let (true, Row::General(g)) = (coefficients, row.kind) {
                    let d = qp.D.get(k);
                    let entries = (0..NX)
                        .map(|j| (j, qp.C[k][(g, j)]))
                        .chain((0..NU).filter_map(|j| d.map(|d| (NX + j, d[(g, j)]))));
                    // Within the capacity reserved at construction: no allocation.
                    row.coef.clear();
                    row.coef.extend(entries.filter(|&(_, c)| c != 0.0));
                }
            }
            if !rows.has_soft {
                continue;
            }
            for row in rows.items.iter_mut() {
                let soft = row.soft;
                row.soft_l = soft.is_some() && row.has_lb;
                row.soft_u = soft.is_some() && row.has_ub;
                let penalty = |v: &[DVector<f64>]| soft.map_or(0.0, |i| v[k][i]);
                row.big_z_l = penalty(&qp.Zl);
                row.big_z_u = penalty(&qp.Zu);
                row.z_l = penalty(&qp.zl);
                row.z_u = penalty(&qp.zu);
                // Hard sides keep zero slack parts, so the common formulas hold.
                if !row.soft_l {
                    (row.s_l, row.nu_l, row.ds_l, row.dnu_l) = (0.0, 0.0, 0.0, 0.0);
                }
                if !row.soft_u {
                    (row.s_u, row.nu_u, row.ds_u, row.dnu_u) = (0.0, 0.0, 0.0, 0.0);
                }
            }
        }
    }

    /// `c'z` of row `r` at `(x, u)` (`u` is `None` at k = N).
    #[inline(always)]
    fn row_value(row: &RowState, x: &SVector<f64, NX>, u: Option<&SVector<f64, NU>>) -> f64 {
        match row.kind {
            Row::Input(j) => u.map_or(0.0, |u| u[j]),
            Row::State(i, _) => x[i],
            Row::General(_) => {
                let mut v = 0.0;
                for &(j, c) in &row.coef {
                    if j < NX {
                        v += c * x[j];
                    } else if let Some(u) = u {
                        v += c * u[j - NX];
                    }
                }
                v
            }
        }
    }

    /// Adds `c * w` of row `r` to the gradients `(gx, gu)`.
    #[inline(always)]
    fn add_row_gradient(row: &RowState, w: f64, gx: &mut SVector<f64, NX>, gu: &mut SVector<f64, NU>) {
        match row.kind {
            Row::Input(j) => gu[j] += w,
            Row::State(i, _) => gx[i] += w,
            Row::General(_) => {
                for &(j, c) in &row.coef {
                    if j < NX {
                        gx[j] += c * w;
                    } else {
                        gu[j - NX] += c * w;
                    }
                }
            }
        }
    }

    /// Constraint values, primal residuals and the dynamics residuals.
    #[inline(always)]
    fn primal_residuals<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) -> f64 {
        let n = self.dims.n;
        // x_0 is pinned to x0 by the direction, so after a damped step it
        // can still be off.
        let mut worst = amax_nan((qp.x0 - self.x[0]).as_slice());
        for k in 0..n {
            self.r_dyn[k] = if self.primal_zero {
                qp.b[k]
            } else {
                let mut r = qp.b[k];
                gemv_acc::<FMA, _, _>(&mut r, &qp.A[k], &self.x[k]);
                gemv_acc::<FMA, _, _>(&mut r, &qp.B[k], &self.u[k]);
                r - self.x[k + 1]
            };
            worst = max_nan(worst, amax_nan(self.r_dyn[k].as_slice()));
        }
        for k in 0..=n {
            let u = (k < n).then(|| &self.u[k]);
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let v = Self::row_value(row, &self.x[k], u);
                row.value = v;
                let (s_l, s_u) = if rows.has_soft { (row.s_l, row.s_u) } else { (0.0, 0.0) };
                if row.has_lb {
                    row.r_l = v - row.lb + s_l - row.t_l;
                    worst = max_nan(worst, row.r_l.abs());
                }
                if row.has_ub {
                    row.r_u = row.ub - v + s_u - row.t_u;
                    worst = max_nan(worst, row.r_u.abs());
                }
            }
        }
        worst
    }

    /// The cost gradients `H z + g` at the iterate.
    #[inline(always)]
    fn cost_gradients<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) {
        let n = self.dims.n;
        if self.primal_zero {
            self.gx_cost.copy_from_slice(&qp.q);
            self.gu_cost.copy_from_slice(&qp.r);
            return;
        }
        for k in 0..=n {
            let mut gx = qp.q[k];
            gemv_acc::<FMA, _, _>(&mut gx, &qp.Q[k], &self.x[k]);
            if k < n {
                gemv_tr_acc::<FMA, _, _>(&mut gx, &qp.S[k], &self.u[k]);
                let mut gu = qp.r[k];
                gemv_acc::<FMA, _, _>(&mut gu, &qp.R[k], &self.u[k]);
                gemv_acc::<FMA, _, _>(&mut gu, &qp.S[k], &self.x[k]);
                self.gu_cost[k] = gu;
            }
            self.gx_cost[k] = gx;
        }
    }

    /// Stationarity residual of the full KKT system (inf-norm), from the
    /// cost gradients of [`Self::cost_gradients`].
    #[inline(always)]
    fn stationarity<const FMA: bool>(&self, qp: &OcpQp<NX, NU>) -> f64 {
        let n = self.dims.n;
        let mut worst = 0.0f64;
        for k in 0..=n {
            let mut gx = self.gx_cost[k];
            let mut gu = SVector::<f64, NU>::zeros();
            if k < n {
                gemv_acc::<FMA, _, _>(&mut gx, &self.a_t[k], &self.pi[k]);
                gu = self.gu_cost[k];
                gemv_tr_acc::<FMA, _, _>(&mut gu, &qp.B[k], &self.pi[k]);
            }
            if k > 0 {
                gx -= self.pi[k - 1];
            }
            let rows = &self.rows[k];
            for row in &rows.items {
                let w = row.lam_u - row.lam_l;
                Self::add_row_gradient(row, w, &mut gx, &mut gu);
            }
            // x_0 is fixed: its stationarity is absorbed by the x0 multiplier.
            if k > 0 {
                worst = max_nan(worst, amax_nan(gx.as_slice()));
            }
            if k < n {
                worst = max_nan(worst, amax_nan(gu.as_slice()));
            }
        }
        worst
    }

    #[inline(always)]
    fn mean_complementarity(&self) -> f64 {
        self.complementarity_after(0.0)
    }

    /// Refreshes the stationarity residuals of the penalised slacks,
    /// `z + Z s − λ − ν`, and returns their largest magnitude.
    #[inline(always)]
    fn slack_stationarity(&mut self) -> f64 {
        let mut worst = 0.0f64;
        for rows in self.rows.iter_mut().filter(|rows| rows.any_soft()) {
            for row in rows.items.iter_mut() {
                if row.soft_l {
                    row.rs_l = row.z_l + row.big_z_l * row.s_l - row.lam_l - row.nu_l;
                    worst = max_nan(worst, row.rs_l.abs());
                }
                if row.soft_u {
                    row.rs_u = row.z_u + row.big_z_u * row.s_u - row.lam_u - row.nu_u;
                    worst = max_nan(worst, row.rs_u.abs());
                }
            }
        }
        worst
    }

    /// The largest multiplier of any row or slack (unbounded sides hold 0).
    #[inline(always)]
    fn max_multiplier(&self) -> f64 {
        let mut max = 0.0f64;
        for rows in &self.rows {
            for row in &rows.items {
                max = max.max(row.lam_l).max(row.lam_u);
            }
            for row in &rows.items {
                max = max.max(row.nu_l).max(row.nu_u);
            }
        }
        max
    }

    /// Backward Riccati factorisation of the barrier-augmented LQR.
    #[inline(always)]
    fn factorize<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) -> Result<(), QpError> {
        let n = self.dims.n;
        self.factorized = false;
        self.factorizations += 1;
        let mut largest_weight = 0.0f64;
        for rows in &mut self.rows {
            for row in rows.items.iter_mut() {
                // A slack that reached zero would give an infinite weight; a
                // huge finite one fixes the row just as well.
                row.weight_l = if row.has_lb { (row.lam_l / row.t_l).min(MAX_WEIGHT) } else { 0.0 };
                row.weight_u = if row.has_ub { (row.lam_u / row.t_u).min(MAX_WEIGHT) } else { 0.0 };
                // A soft row's Hessian weight is at most its barrier weight.
                largest_weight = max_nan(largest_weight, max_nan(row.weight_l, row.weight_u));
            }
            if rows.any_soft() {
                for row in rows.items.iter_mut() {
                    (row.hess_l, row.hess_u) = (row.weight_l, row.weight_u);
                    if row.soft_l {
                        let ws = (row.nu_l / row.s_l).min(MAX_WEIGHT);
                        let (w, curvature) = (row.weight_l, row.big_z_l + ws);
                        row.ws_l = ws;
                        row.den_l = curvature + w;
                        row.hess_l = if w > 0.0 { w * curvature / (curvature + w) } else { 0.0 };
                    }
                    if row.soft_u {
                        let ws = (row.nu_u / row.s_u).min(MAX_WEIGHT);
                        let (w, curvature) = (row.weight_u, row.big_z_u + ws);
                        row.ws_u = ws;
                        row.den_u = curvature + w;
                        row.hess_u = if w > 0.0 { w * curvature / (curvature + w) } else { 0.0 };
                    }
                }
            }
        }
        let terminal = &mut self.factors[n];
        terminal.P.copy_from(&qp.Q[n]);
        Self::add_barrier_hessian(&self.rows[n], &mut terminal.P, None, None);
        for k in (0..n).rev() {
            let (head, tail) = self.factors.split_at_mut(k + 1);
            let (f, next) = (&mut head[k], &tail[0]);
            // Barrier-augmented stage blocks, accumulated in place:
            // f.P <- Q̃, f.Rux <- S̃, f.L <- R̃.
            f.P.copy_from(&qp.Q[k]);
            f.Rux.copy_from(&qp.S[k]);
            f.L.copy_from(&qp.R[k]);
            Self::add_barrier_hessian(&self.rows[k], &mut f.P, Some(&mut f.Rux), Some(&mut f.L));
            // Products with A or B on the right skip their structural zeros
            // (most of the quadrotor's RK4 sensitivity is zero or identity).
            let (a_nz, b_nz) = (&self.a_pattern[k], &self.b_pattern[k]);
            gemm_pattern::<FMA, _, _, _>(&mut self.pa, &next.P, &qp.A[k], a_nz, false);
            gemm_pattern::<FMA, _, _, _>(&mut self.pb, &next.P, &qp.B[k], b_nz, false);
            transpose_into(&mut self.pa_t, &self.pa);
            transpose_into(&mut self.pb_t, &self.pb);
            gemm_pattern::<FMA, _, _, _>(&mut f.L, &self.pb_t, &qp.B[k], b_nz, true); // Ruu = R̃ + B'PB
            gemm_pattern::<FMA, _, _, _>(&mut f.Rux, &self.pb_t, &qp.A[k], a_nz, true); // Rux = S̃ + B'PA
            gemm_pattern::<FMA, _, _, _>(&mut f.P, &self.pa_t, &qp.A[k], a_nz, true); // Q̃ + A'PA
            let ruu = f.L;
            if !cholesky_in_place(&mut f.L) {
                // Round-off in P (barrier weights near their cap cancel in
                // Q̃ + A'PA − K'RK) can leave R + B'PB a hair short of
                // definite: regularise, more each time, up to 1e-4 of its
                // diagonal. The direction is then inexact, which the
                // iteration absorbs; the convergence test stays exact.
                let scale = ruu.diagonal().amax().max(1.0);
                let mut shift = self.settings.regularization;
                let factored = loop {
                    f.L = ruu;
                    for i in 0..NU {
                        f.L[(i, i)] += shift * scale;
                    }
                    if cholesky_in_place(&mut f.L) {
                        break true;
                    }
                    if shift >= 1e-4 {
                        break false;
                    }
                    shift = (shift * 100.0).min(1e-4);
                };
                if !factored && !crate::model::all_finite(ruu.as_slice()) {
                    // Non-finite data, not an indefinite Hessian.
                    return Err(QpError::Numerical(format!("non-finite R + B'PB at stage {k}")));
                }
                if !factored {
                    return Err(QpError::NotConvex { stage: k });
                }
                largest_weight = f64::INFINITY;
            }
            // V = L^-1 Rux; P = Q̃ + A'PA − V'V; K = −L^-T V.
            f.K.copy_from(&f.Rux);
            forward_substitute(&f.L, &mut f.K);
            subtract_gram(&mut f.P, &f.K);
            for i in 0..NX {
                for j in 0..i {
                    let mean = 0.5 * (f.P[(i, j)] + f.P[(j, i)]);
                    f.P[(i, j)] = mean;
                    f.P[(j, i)] = mean;
                }
            }
            backward_substitute(&f.L, &mut f.K);
            f.K.neg_mut();
        }
        self.factorized = true;
        self.factor_weight = largest_weight;
        Ok(())
    }

    /// Adds `c diag(weight) c'` of the rows of stage `k` to its Hessian blocks.
    #[inline(always)]
    fn add_barrier_hessian(
        rows: &Rows,
        Q: &mut SMatrix<f64, NX, NX>,
        mut S: Option<&mut SMatrix<f64, NU, NX>>,
        mut R: Option<&mut SMatrix<f64, NU, NU>>,
    ) {
        for row in &rows.items {
            // Soft rows: the effective weight of each row and its slack.
            let w = if rows.has_soft { row.hess_l + row.hess_u } else { row.weight_l + row.weight_u };
            if w == 0.0 {
                continue;
            }
            match row.kind {
                Row::Input(j) => {
                    if let Some(R) = R.as_deref_mut() {
                        R[(j, j)] += w;
                    }
                }
                Row::State(i, _) => Q[(i, i)] += w,
                Row::General(_) => {
                    // Only the nonzero coefficients: `w c c'` in the blocks
                    // of [x; u] that they touch, in the order of the dense
                    // loops (the same sums, without the zero terms).
                    for &(a, ca) in &row.coef {
                        for &(b, cb) in &row.coef {
                            match (a < NX, b < NX) {
                                (true, true) => Q[(a, b)] += w * ca * cb,
                                (false, true) => {
                                    if let Some(S) = S.as_deref_mut() {
                                        S[(a - NX, b)] += w * ca * cb;
                                    }
                                }
                                (false, false) => {
                                    if let Some(R) = R.as_deref_mut() {
                                        R[(a - NX, b - NX)] += w * ca * cb;
                                    }
                                }
                                (true, false) => {}
                            }
                        }
                    }
                }
            }
        }
    }

    /// Solves the Newton system for the complementarity right-hand sides in
    /// `rc_l`, `rc_u`, using the current factorisation and the cost
    /// gradients of [`Self::cost_gradients`]; writes the search
    /// direction into `dx, du, pi_new, dt_*, dlam_*`.
    #[inline(always)]
    fn solve_direction<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) {
        let n = self.dims.n;
        // Gradients of the LQR: H z + g + c(λ_u − λ_l) − c[(rc_u + λ_u r_u)/t_u − (rc_l + λ_l r_l)/t_l].
        for k in 0..=n {
            let mut gx = self.gx_cost[k];
            let mut gu = if k < n { self.gu_cost[k] } else { SVector::<f64, NU>::zeros() };
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let mut w = row.lam_u - row.lam_l;
                if row.has_ub {
                    let mut g = row.rc_u / row.t_u + row.weight_u * row.r_u;
                    if rows.has_soft && row.soft_u {
                        // ds_u = (a_u + w_u c'dz) / den_u with a_u = b_u − g;
                        // g + w_u a_u / den_u is formed as
                        // (g (Z_u + ν/s) + w_u b_u) / den_u: on an active
                        // row w_u ≈ den_u, and the direct form cancels.
                        let b = -row.rs_u - row.rcs_u / row.s_u;
                        row.a_u = b - g;
                        let curvature = row.big_z_u + row.ws_u;
                        g = (g * curvature + row.weight_u * b) / row.den_u;
                    }
                    w -= g;
                }
                if row.has_lb {
                    let mut g = row.rc_l / row.t_l + row.weight_l * row.r_l;
                    if rows.has_soft && row.soft_l {
                        let b = -row.rs_l - row.rcs_l / row.s_l;
                        row.a_l = b - g;
                        let curvature = row.big_z_l + row.ws_l;
                        g = (g * curvature + row.weight_l * b) / row.den_l;
                    }
                    w += g;
                }
                row.grad = w;
                Self::add_row_gradient(row, w, &mut gx, &mut gu);
            }
            self.factors[k].gx = gx;
            self.factors[k].gu = gu;
        }
        // Backward pass for the affine terms.
        self.factors[n].p = self.factors[n].gx;
        for k in (0..n).rev() {
            let (head, tail) = self.factors.split_at_mut(k + 1);
            let (f, next) = (&mut head[k], &tail[0]);
            let mut v = next.p;
            gemv_acc::<FMA, _, _>(&mut v, &next.P, &self.r_dyn[k]);
            let mut kff = f.gu;
            gemv_tr_acc::<FMA, _, _>(&mut kff, &qp.B[k], &v);
            cholesky_solve(&f.L, &mut kff);
            f.kff = -kff;
            let mut p = f.gx;
            gemv_acc::<FMA, _, _>(&mut p, &self.a_t[k], &v);
            gemv_tr_acc::<FMA, _, _>(&mut p, &f.Rux, &f.kff);
            f.p = p;
        }
        // Forward roll-out; x_0 is fixed, so dx_0 = x0 − x_0.
        self.dx[0] = qp.x0 - self.x[0];
        for k in 0..n {
            let f = &self.factors[k];
            let mut du = f.kff;
            gemv_acc::<FMA, _, _>(&mut du, &f.K, &self.dx[k]);
            self.du[k] = du;
            let mut dx = self.r_dyn[k];
            gemv_acc::<FMA, _, _>(&mut dx, &qp.A[k], &self.dx[k]);
            gemv_acc::<FMA, _, _>(&mut dx, &qp.B[k], &du);
            self.dx[k + 1] = dx;
            let next = &self.factors[k + 1];
            let mut pi = next.p;
            gemv_acc::<FMA, _, _>(&mut pi, &next.P, &dx);
            self.pi_new[k] = pi;
        }
        // Slack and multiplier directions.
        for k in 0..=n {
            let u = (k < n).then(|| &self.du[k]);
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let dv = Self::row_value(row, &self.dx[k], u);
                let (mut ds_l, mut ds_u) = (0.0, 0.0);
                if rows.has_soft {
                    if row.soft_l {
                        ds_l = (row.a_l - row.weight_l * dv) / row.den_l;
                        row.ds_l = ds_l;
                        row.dnu_l = -row.rcs_l / row.s_l - row.ws_l * ds_l;
                    }
                    if row.soft_u {
                        ds_u = (row.a_u + row.weight_u * dv) / row.den_u;
                        row.ds_u = ds_u;
                        row.dnu_u = -row.rcs_u / row.s_u - row.ws_u * ds_u;
                    }
                }
                if row.has_lb {
                    row.dt_l = dv + ds_l + row.r_l;
                    row.dlam_l = -row.rc_l / row.t_l - row.weight_l * row.dt_l;
                }
                if row.has_ub {
                    row.dt_u = -dv + ds_u + row.r_u;
                    row.dlam_u = -row.rc_u / row.t_u - row.weight_u * row.dt_u;
                }
            }
        }
    }

    /// Largest step in (0, `cap`] that keeps slacks and multipliers
    /// non-negative.
    #[inline(always)]
    fn max_step(&self, cap: f64) -> f64 {
        let mut alpha = cap;
        let mut limit = |v: f64, dv: f64| {
            if dv < 0.0 {
                // Never negative, even if round-off left `v` below zero.
                alpha = alpha.min((-v / dv).max(0.0));
            }
        };
        for rows in &self.rows {
            for row in &rows.items {
                if row.has_lb {
                    limit(row.t_l, row.dt_l);
                    limit(row.lam_l, row.dlam_l);
                }
                if row.has_ub {
                    limit(row.t_u, row.dt_u);
                    limit(row.lam_u, row.dlam_u);
                }
            }
            if rows.has_soft {
                for row in &rows.items {
                    if row.soft_l {
                        limit(row.s_l, row.ds_l);
                        limit(row.nu_l, row.dnu_l);
                    }
                    if row.soft_u {
                        limit(row.s_u, row.ds_u);
                        limit(row.nu_u, row.dnu_u);
                    }
                }
            }
        }
        alpha
    }

    #[inline(always)]
    fn complementarity_after(&self, alpha: f64) -> f64 {
        let (mut sum, mut m) = (0.0, 0usize);
        for rows in &self.rows {
            for row in &rows.items {
                if row.has_lb {
                    sum += (row.t_l + alpha * row.dt_l) * (row.lam_l + alpha * row.dlam_l);
                    m += 1;
                }
                if row.has_ub {
                    sum += (row.t_u + alpha * row.dt_u) * (row.lam_u + alpha * row.dlam_u);
                    m += 1;
                }
            }
            if rows.has_soft {
                for row in &rows.items {
                    if row.soft_l {
                        sum += (row.s_l + alpha * row.ds_l) * (row.nu_l + alpha * row.dnu_l);
                        m += 1;
                    }
                    if row.soft_u {
                        sum += (row.s_u + alpha * row.ds_u) * (row.nu_u + alpha * row.dnu_u);
                        m += 1;
                    }
                }
            }
        }
        if m == 0 { 0.0 } else { sum / m as f64 }
    }

    /// Warm start from the previous QP's solution: in an SQP or RTI loop the
    /// previous step has been applied, so the new step starts at zero; the
    /// multipliers and the active set carry over.
    #[inline(always)]
    fn initialize_warm(&mut self) {
        self.x.iter_mut().for_each(|v| v.fill(0.0));
        self.u.iter_mut().for_each(|v| v.fill(0.0));
        self.primal_zero = true;
        self.lift_off_boundary();
    }

    /// Slacks from the current primal point and multipliers from the last
    /// solution, lifted off the boundary (input bounds by
    /// `warm_start_floor`, relative; other rows to the complementarity
    /// `warm_start_mu`), so the iteration starts inside but close to the
    /// previous optimum.
    #[inline(always)]
    fn lift_off_boundary(&mut self) {
        let n = self.dims.n;
        let floor = self.settings.warm_start_floor;
        let mu_w = self.settings.warm_start_mu;
        let thr = self.settings.min_initial_slack;
        let lam_scale = self.max_multiplier().max(1e-8);
        for k in 0..=n {
            let u = (k < n).then(|| &self.u[k]);
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let v = Self::row_value(row, &self.x[k], u);
                let width = row.ub - row.lb;
                let t_floor = floor * if width.is_finite() { width.min(thr / floor) } else { thr / floor };
                if let Row::Input(_) = row.kind {
                    // Input boxes keep the relative lift: on the nominal
                    // OCP (input boxes only) the complementarity target
                    // took more iterations with an infeasible reference
                    // (RTI 6.0 QP iterations per step against 5.1).
                    if rows.has_soft && row.soft_l {
                        row.s_l = row.s_l.max(t_floor);
                        row.nu_l = row.nu_l.max(floor * lam_scale);
                    }
                    if rows.has_soft && row.soft_u {
                        row.s_u = row.s_u.max(t_floor);
                        row.nu_u = row.nu_u.max(floor * lam_scale);
                    }
                    let (s_l, s_u) = if rows.has_soft { (row.s_l, row.s_u) } else { (0.0, 0.0) };
                    if row.has_lb {
                        row.t_l = (v - row.lb + s_l).max(t_floor);
                        row.lam_l = row.lam_l.max(floor * lam_scale);
                    }
                    if row.has_ub {
                        row.t_u = (row.ub - v + s_u).max(t_floor);
                        row.lam_u = row.lam_u.max(floor * lam_scale);
                    }
                    continue;
                }
                // Penalised slacks carry over (they are not deltas); the
                // slack of an inactive soft side sits at 0 with ν at its L1
                // penalty, and a fixed floor there (Z s, with Z = 1e4)
                // would start the slack's stationarity far off.
                if rows.has_soft && row.soft_l {
                    row.s_l = row.s_l.max(t_floor.min(mu_w / row.nu_l));
                    row.nu_l = row.nu_l.max(mu_w / row.s_l);
                }
                if rows.has_soft && row.soft_u {
                    row.s_u = row.s_u.max(t_floor.min(mu_w / row.nu_u));
                    row.nu_u = row.nu_u.max(mu_w / row.s_u);
                }
                let (s_l, s_u) = if rows.has_soft { (row.s_l, row.s_u) } else { (0.0, 0.0) };
                if row.has_lb {
                    row.t_l = (v - row.lb + s_l).max(t_floor);
                    row.lam_l = row.lam_l.max(mu_w / row.t_l);
                }
                if row.has_ub {
                    row.t_u = (row.ub - v + s_u).max(t_floor);
                    row.lam_u = row.lam_u.max(mu_w / row.t_u);
                }
            }
        }
    }

    /// Starting point: the LQR solution without inequalities, its slacks
    /// shifted into the interior, multipliers on the central path.
    #[inline(always)]
    fn initialize<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) -> Result<(), QpError> {
        let n = self.dims.n;
        self.x.iter_mut().for_each(|v| v.fill(0.0));
        self.u.iter_mut().for_each(|v| v.fill(0.0));
        self.primal_zero = true;
        self.pi.iter_mut().for_each(|v| v.fill(0.0));
        for rows in &mut self.rows {
            for row in rows.items.iter_mut() {
                (row.t_l, row.t_u, row.lam_l, row.lam_u) = (1.0, 1.0, 0.0, 0.0);
                (row.r_l, row.r_u, row.rc_l, row.rc_u) = (0.0, 0.0, 0.0, 0.0);
                // The penalised slacks do not enter the first (LQR) solve: a
                // zero barrier weight decouples them.
                (row.rs_l, row.rs_u, row.rcs_l, row.rcs_u) = (0.0, 0.0, 0.0, 0.0);
                if row.soft_l {
                    (row.s_l, row.nu_l) = (1.0, 1.0);
                }
                if row.soft_u {
                    (row.s_u, row.nu_u) = (1.0, 1.0);
                }
            }
        }
        self.primal_residuals::<FMA>(qp);
        self.factorize::<FMA>(qp)?;
        for row in self.rows.iter_mut().flat_map(|rows| rows.items.iter_mut()) {
            (row.r_l, row.r_u) = (0.0, 0.0);
        }
        self.cost_gradients::<FMA>(qp);
        self.solve_direction::<FMA>(qp);
        self.primal_zero = false;
        for k in 0..=n {
            self.x[k] += self.dx[k];
            if k < n {
                self.u[k] += self.du[k];
                self.pi[k] = self.pi_new[k];
            }
        }
        // Slacks as Mehrotra starts them: those of the LQR solution, all
        // shifted by 1.5 times the worst violation, so that every slack is
        // positive and none is tiny next to the violations; multipliers on
        // the central path at μ0 = the mean slack. (Clamping violated
        // slacks at a floor instead left a large primal residual and a
        // badly centred start: 16 iterations on the benchmark QP, 9-10 now.)
        // Soft sides take up their violation in the penalised slack instead
        // (an infeasible hard part must not shift every other row).
        let mut worst_raw = f64::INFINITY;
        for k in 0..=n {
            let u = (k < n).then(|| &self.u[k]);
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let v = Self::row_value(row, &self.x[k], u);
                if row.has_lb {
                    row.t_l = v - row.lb;
                    if !row.soft_l {
                        worst_raw = worst_raw.min(row.t_l);
                    }
                }
                if row.has_ub {
                    row.t_u = row.ub - v;
                    if !row.soft_u {
                        worst_raw = worst_raw.min(row.t_u);
                    }
                }
            }
        }
        let shift = (-1.5 * worst_raw).max(0.0);
        let thr = self.settings.min_initial_slack;
        let (mut sum, mut m) = (0.0, 0usize);
        for rows in &mut self.rows {
            for row in rows.items.iter_mut() {
                // A floor keeps a slack that sits exactly on its bound off
                // zero; narrow boxes (torques of a few mN m) get a narrow one.
                let width = row.ub - row.lb;
                let floor = if width.is_finite() { thr.min(0.25 * width).max(1e-12) } else { thr };
                if row.soft_l {
                    let raw = row.t_l;
                    row.s_l = (-raw).max(0.0) + floor.max(shift);
                    row.t_l = raw + row.s_l;
                    sum += row.s_l + row.t_l;
                    m += 2;
                } else if row.has_lb {
                    row.t_l = (row.t_l + shift).max(floor);
                    sum += row.t_l;
                    m += 1;
                }
                if row.soft_u {
                    let raw = row.t_u;
                    row.s_u = (-raw).max(0.0) + floor.max(shift);
                    row.t_u = raw + row.s_u;
                    sum += row.s_u + row.t_u;
                    m += 2;
                } else if row.has_ub {
                    row.t_u = (row.t_u + shift).max(floor);
                    sum += row.t_u;
                    m += 1;
                }
            }
        }
        let mu0 = if m == 0 { 1.0 } else { sum / m as f64 };
        for rows in &mut self.rows {
            for row in rows.items.iter_mut() {
                if row.has_lb {
                    row.lam_l = mu0 / row.t_l;
                }
                if row.has_ub {
                    row.lam_u = mu0 / row.t_u;
                }
                if row.soft_l {
                    row.nu_l = mu0 / row.s_l;
                }
                if row.soft_u {
                    row.nu_u = mu0 / row.s_u;
                }
            }
        }
        Ok(())
    }

    #[inline(always)]
    fn write_solution(&self, qp: &OcpQp<NX, NU>, sol: &mut OcpQpSolution<NX, NU>) {
        sol.x.copy_from_slice(&self.x);
        sol.u.copy_from_slice(&self.u);
        sol.pi.copy_from_slice(&self.pi);
        for (k, rows) in self.rows.iter().enumerate() {
            for row in &rows.items {
                let (l, u) = (if row.has_lb { row.lam_l } else { 0.0 }, if row.has_ub { row.lam_u } else { 0.0 });
                match row.kind {
                    Row::Input(j) => {
                        sol.lam_lbu[k][j] = l;
                        sol.lam_ubu[k][j] = u;
                    }
                    Row::State(_, b) => {
                        sol.lam_lbx[k][b] = l;
                        sol.lam_ubx[k][b] = u;
                    }
                    Row::General(g) => {
                        sol.lam_lg[k][g] = l;
                        sol.lam_ug[k][g] = u;
                    }
                }
            }
        }
        if self.dims.has_soft_rows() {
            for (k, rows) in self.rows.iter().enumerate() {
                for row in &rows.items {
                    if let Some(i) = row.soft {
                        sol.lam_sl[k][i] = row.nu_l;
                        sol.lam_su[k][i] = row.nu_u;
                    }
                }
            }
            sol.set_exact_slacks(qp);
        }
    }

    /// Primal, stationarity and complementarity residuals of the iterate
    /// (also refreshes the primal residual vectors).
    #[inline(always)]
    fn residuals<const FMA: bool>(&mut self, qp: &OcpQp<NX, NU>) -> Residuals {
        let primal = self.primal_residuals::<FMA>(qp);
        self.cost_gradients::<FMA>(qp);
        let stat = max_nan(self.stationarity::<FMA>(qp), self.slack_stationarity());
        let mu = self.mean_complementarity();
        // Stationarity relative to the size of the gradients and
        // multipliers: unstable dynamics over long horizons make both
        // large, and an absolute 1e-10 is then below round-off.
        let mut stat_scale = 1.0f64;
        for v in self.pi.iter().chain(&qp.q) {
            stat_scale = stat_scale.max(v.amax());
        }
        for v in &qp.r {
            stat_scale = stat_scale.max(v.amax());
        }
        Residuals { primal, stat, mu, stat_scale }
    }

    /// The one acceptance test: residuals within `slack` times the
    /// tolerances, and every bounded slack and multiplier strictly positive.
    #[inline(always)]
    fn accepts(&self, r: &Residuals, slack: f64) -> bool {
        let s = &self.settings;
        r.primal <= slack * s.tol_eq
            && r.stat <= slack * s.tol_stat * r.stat_scale
            && r.mu <= slack * s.tol_comp
            && self.strictly_interior()
    }

    /// Whether every inequality row bounds an input (no state bounds, no
    /// general rows with a finite side).
    #[inline(always)]
    fn only_input_bounds(&self) -> bool {
        self.rows
            .iter()
            .all(|rows| rows.items.iter().all(|row| matches!(row.kind, Row::Input(_)) || !(row.has_lb || row.has_ub)))
    }

    /// Every slack and multiplier of a bounded side is positive (NaN is not).
    #[inline(always)]
    fn strictly_interior(&self) -> bool {
        self.rows.iter().all(|rows| {
            rows.items.iter().all(|row| {
                (!row.has_lb || (row.t_l > 0.0 && row.lam_l > 0.0))
                    && (!row.has_ub || (row.t_u > 0.0 && row.lam_u > 0.0))
                    && (!rows.has_soft
                        || ((!row.soft_l || (row.s_l > 0.0 && row.nu_l > 0.0))
                            && (!row.soft_u || (row.s_u > 0.0 && row.nu_u > 0.0))))
            })
        })
    }

    /// Interior-point iterations from the current starting point.
    #[inline(always)]
    fn iterate<const FMA: bool>(
        &mut self,
        qp: &OcpQp<NX, NU>,
        solution: &mut OcpQpSolution<NX, NU>,
    ) -> Result<QpStats, QpError> {
        let s = self.settings.clone();
        self.accepted = None;
        // After a full step of an exact Newton solve the linear residuals
        // (dynamics, rows, stationarity) are zero up to round-off, as after
        // a hot start's roll-out: then only complementarity and interiority
        // decide, and the full evaluation runs only if they do not pass.
        let mut after_full_step: Option<Residuals> = None;
        for iteration in 0..=s.max_iter {
            let residuals = match after_full_step.take() {
                Some(linear) => {
                    let candidate = Residuals { mu: self.mean_complementarity(), ..linear };
                    if self.accepts(&candidate, 1.0) { candidate } else { self.residuals::<FMA>(qp) }
                }
                None => self.residuals::<FMA>(qp),
            };
            let Residuals { primal, stat, mu, .. } = residuals;
            if !(primal.is_finite() && stat.is_finite() && mu.is_finite()) {
                return Err(QpError::Numerical(format!("non-finite iterate at interior-point iteration {iteration}")));
            }
            if self.accepts(&residuals, 1.0) {
                self.write_solution(qp, solution);
                self.warm = true;
                self.accepted = Some(residuals);
                return Ok(QpStats { iterations: iteration, factorizations: self.factorizations, rebuilt: false });
            }
            if iteration == s.max_iter {
                break;
            }
            // Multipliers that grow without bound while the primal residual
            // stays put certify infeasibility in practice.
            if self.max_multiplier() > 1e14 && primal > s.tol_eq {
                // Only input boxes (checked lb <= ub) always admit a point:
                // there the stall is numerical, not infeasibility.
                if self.only_input_bounds() {
                    return Err(QpError::Numerical(format!(
                        "the interior point stalled at iteration {iteration} on a QP that is feasible by construction (input bounds only); the data is probably badly scaled"
                    )));
                }
                return Err(QpError::Infeasible);
            }
            if let Err(e) = self.factorize::<FMA>(qp) {
                // Past the point where the barrier conditioning allows more
                // progress: accept a nearly converged iterate (Clarabel's
                // "almost solved"), otherwise report the failure.
                if self.accepts(&residuals, 1e3) {
                    self.write_solution(qp, solution);
                    return Ok(QpStats { iterations: iteration, factorizations: self.factorizations, rebuilt: false });
                }
                return Err(e);
            }
            // Predictor.
            for rows in &mut self.rows {
                for row in rows.items.iter_mut() {
                    row.rc_l = row.t_l * row.lam_l;
                    row.rc_u = row.t_u * row.lam_u;
                }
                if rows.has_soft {
                    for row in rows.items.iter_mut() {
                        row.rcs_l = row.s_l * row.nu_l;
                        row.rcs_u = row.s_u * row.nu_u;
                    }
                }
            }
            self.solve_direction::<FMA>(qp);
            let alpha_aff = self.max_step(1.0);
            let mu_aff = self.complementarity_after(alpha_aff);
            let sigma = if mu > 0.0 { (mu_aff / mu).powi(3).min(1.0) } else { 0.0 };
            // Corrector with Mehrotra's second-order term. When the affine
            // step is blocked early, its second-order term points nowhere
            // useful and can make μ cycle: centre instead.
            let (sigma, second_order) = if alpha_aff < 0.1 { (sigma.max(0.5), 0.0) } else { (sigma, 1.0) };
            for rows in &mut self.rows {
                for row in rows.items.iter_mut() {
                    row.rc_l = row.t_l * row.lam_l + second_order * row.dt_l * row.dlam_l - sigma * mu;
                    row.rc_u = row.t_u * row.lam_u + second_order * row.dt_u * row.dlam_u - sigma * mu;
                }
                if rows.any_soft() {
                    for row in rows.items.iter_mut() {
                        let centre = |soft: bool| if soft { sigma * mu } else { 0.0 };
                        row.rcs_l = row.s_l * row.nu_l + second_order * row.ds_l * row.dnu_l - centre(row.soft_l);
                        row.rcs_u = row.s_u * row.nu_u + second_order * row.ds_u * row.dnu_u - centre(row.soft_u);
                    }
                }
            }
            self.solve_direction::<FMA>(qp);
            // A full step when the boundary is far enough (the linear
            // residuals then vanish), else a fraction of the way to it.
            // The fraction goes to 1 with μ (as in IPOPT): with τ fixed at
            // 0.995, multipliers of inactive rows that the step sends to 0
            // would hold every residual to a 200-fold cut per iteration. It
            // stays below 1, or a blocking slack would land on 0 once
            // 1 − μ rounds to 1.
            let fraction = s.step_fraction.max(1.0 - mu).min(MAX_STEP_FRACTION);
            let alpha = (fraction * self.max_step(f64::INFINITY)).min(1.0);
            self.take_step(alpha);
            if alpha == 1.0 {
                let response = self.primal_step_size();
                if let Some(round_off) = self.round_off_bound(response) {
                    after_full_step = Some(Residuals { primal: round_off, stat: round_off, mu, ..residuals });
                }
            }
        }
        let primal = self.primal_residuals::<FMA>(qp);
        if primal > 1e3 * s.tol_eq.max(1e-9) {
            return Err(QpError::Infeasible);
        }
        Err(QpError::MaxIterations(s.max_iter))
    }

    /// The largest entry of the primal direction `dx, du`.
    #[inline(always)]
    fn primal_step_size(&self) -> f64 {
        let n = self.dims.n;
        let mut size = 0.0f64;
        for k in 0..=n {
            size = max_nan(size, amax_nan(self.dx[k].as_slice()));
            if k < n {
                size = max_nan(size, amax_nan(self.du[k].as_slice()));
            }
        }
        size
    }

    /// A bound on the round-off that a move of size `response` through the
    /// last factorisation leaves in the linear residuals, `ε w (1 + |Δ|)`
    /// with `w` the largest barrier weight (cancellation in `P`), if it is
    /// at most a hundredth of both tolerances; `None` if it is not, or the
    /// factorisation was regularised (then the move is not exact).
    #[inline(always)]
    fn round_off_bound(&self, response: f64) -> Option<f64> {
        let bound = f64::EPSILON * self.factor_weight * (1.0 + response);
        let limit = 1e-2 * self.settings.tol_stat.min(self.settings.tol_eq);
        (response.is_finite() && bound <= limit).then_some(bound)
    }

    /// Moves the iterate by `alpha` times the direction.
    #[inline(always)]
    fn take_step(&mut self, alpha: f64) {
        self.primal_zero = false;
        let n = self.dims.n;
        for k in 0..=n {
            self.x[k] += self.dx[k] * alpha;
            if k < n {
                self.u[k] += self.du[k] * alpha;
                let dpi = self.pi_new[k] - self.pi[k];
                self.pi[k] += dpi * alpha;
            }
        }
        for rows in &mut self.rows {
            for row in rows.items.iter_mut() {
                if row.has_lb {
                    row.t_l += alpha * row.dt_l;
                    row.lam_l += alpha * row.dlam_l;
                }
                if row.has_ub {
                    row.t_u += alpha * row.dt_u;
                    row.lam_u += alpha * row.dlam_u;
                }
            }
            if rows.has_soft {
                for row in rows.items.iter_mut() {
                    if row.soft_l {
                        row.s_l += alpha * row.ds_l;
                        row.nu_l += alpha * row.dnu_l;
                    }
                    if row.soft_u {
                        row.s_u += alpha * row.ds_u;
                        row.nu_u += alpha * row.dnu_u;
                    }
                }
            }
        }
    }

    /// The hot start's only step, for the same QP with a new `x0`: the
    /// response of the last Newton system to the change of `x0` alone,
    /// added to the solution. The system is linear in `x0` and every other
    /// part of its right-hand side stays, so the response is a forward
    /// roll-out through the Riccati gains of the last factorisation (no
    /// factorisation, no backward pass); it keeps the dynamics, the rows and
    /// stationarity of that system exactly. Slacks and multipliers that the
    /// response would push through zero keep a fraction `1 − τ` of their
    /// value instead (those of inactive rows sit next to zero after the last
    /// step, and any push would block a common step length). Returns `None`
    /// when the result does not pass the convergence test (the iterate has
    /// moved).
    ///
    /// Because the response keeps the linear residuals (dynamics, rows,
    /// stationarity) of the accepted solution, only the complementarity
    /// and the interior need checking, unless one of these held back the
    /// response, or round-off could break that exactness: a regularised
    /// factorisation, or barrier weights so large that `ε w |Δ|` reaches a
    /// hundredth of the stationarity tolerance (cancellation in `P`). Then
    /// the full convergence test decides.
    #[inline(always)]
    fn hot_step<const FMA: bool>(
        &mut self,
        qp: &OcpQp<NX, NU>,
        solution: &mut OcpQpSolution<NX, NU>,
    ) -> Option<QpStats> {
        if !self.factorized {
            return None;
        }
        let n = self.dims.n;
        let keep = 1.0 - self.settings.step_fraction;
        // `value + delta`, or the fraction `keep` of `value` if that is more.
        let mut held = false;
        let mut damp = |value: f64, delta: f64| {
            let moved = value + delta;
            let floor = keep * value;
            if moved >= floor {
                moved
            } else {
                held = true;
                floor
            }
        };
        let mut ddx = qp.x0 - self.x[0];
        let mut response = 0.0f64;
        for k in 0..=n {
            let ddu = (k < n).then(|| {
                let mut ddu = SVector::<f64, NU>::zeros();
                gemv_acc::<FMA, _, _>(&mut ddu, &self.factors[k].K, &ddx);
                ddu
            });
            response = max_nan(response, amax_nan(ddx.as_slice()));
            if let Some(ddu) = &ddu {
                response = max_nan(response, amax_nan(ddu.as_slice()));
            }
            let rows = &mut self.rows[k];
            for row in rows.items.iter_mut() {
                let dv = Self::row_value(row, &ddx, ddu.as_ref());
                // The slacks' share of the response (0 on hard sides).
                let (mut ds_l, mut ds_u) = (0.0, 0.0);
                if rows.has_soft && row.soft_l {
                    ds_l = -row.weight_l * dv / row.den_l;
                    row.nu_l = damp(row.nu_l, -row.ws_l * ds_l);
                    row.s_l = damp(row.s_l, ds_l);
                }
                if rows.has_soft && row.soft_u {
                    ds_u = row.weight_u * dv / row.den_u;
                    row.nu_u = damp(row.nu_u, -row.ws_u * ds_u);
                    row.s_u = damp(row.s_u, ds_u);
                }
                if row.has_lb {
                    let dt = dv + ds_l;
                    row.t_l = damp(row.t_l, dt);
                    row.lam_l = damp(row.lam_l, -row.weight_l * dt);
                }
                if row.has_ub {
                    let dt = -dv + ds_u;
                    row.t_u = damp(row.t_u, dt);
                    row.lam_u = damp(row.lam_u, -row.weight_u * dt);
                }
            }
            self.x[k] += ddx;
            if let Some(ddu) = ddu {
                self.u[k] += ddu;
                let mut next = SVector::<f64, NX>::zeros();
                gemv_acc::<FMA, _, _>(&mut next, &qp.A[k], &ddx);
                gemv_acc::<FMA, _, _>(&mut next, &qp.B[k], &ddu);
                ddx = next;
                gemv_acc::<FMA, _, _>(&mut self.pi[k], &self.factors[k + 1].P, &ddx);
            }
        }
        self.primal_zero = false;
        let exact = !held && self.round_off_bound(response).is_some();
        let residuals = match self.accepted {
            Some(last) if exact => Residuals { mu: self.mean_complementarity(), ..last },
            _ => self.residuals::<FMA>(qp),
        };
        let accepted = self.accepts(&residuals, 1.0).then_some(residuals);
        self.accepted = accepted;
        accepted?;
        self.write_solution(qp, solution);
        self.warm = true;
        Some(QpStats { iterations: 1, factorizations: 0, rebuilt: false })
    }

    /// [`QpSolver::solve`] compiled for AVX2 and FMA: the whole solve is
    /// inlined below here, so LLVM compiles the tree with 4-wide vectors.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_avx2_fma(
        &mut self,
        qp: &OcpQp<NX, NU>,
        solution: &mut OcpQpSolution<NX, NU>,
    ) -> Result<QpStats, QpError> {
        // Fused multiply-adds (`solve_inline::<true>`) cut more
        // instructions, but their different rounding sent hard QPs of the
        // test suite to the iteration limit (the lemniscate reference, a
        // cold random QP, a soft-row QP): until that is resolved this build
        // rounds exactly as the baseline one. The cause is not the rounding
        // but the accuracy floor of the Newton solve: on those QPs primal
        // and stationarity residuals meet the tolerances while μ is still
        // above `tol_comp` (1e-13 absolute); the next full step (σ ≈ 1e-10)
        // puts the slacks of rows with multipliers of 1e2-1e3 at 1e-17-1e-24,
        // the weights λ/t reach `MAX_WEIGHT`, R + B'PB needs regularising,
        // and the stationarity residual jumps to 1e-7-1e-5 (tolerances
        // 6e-9-1.5e-7), after which centring steps of 1e-6 length stall.
        // The baseline rounding hits the same edge (the cold QP: a blow-up
        // at iteration 19, converged at 35) and merely recovers in time.
        // Flooring σμ at 0.1 `tol_comp` fixed the cold QP only: with
        // λ ≈ 350, μ = 1e-14 still asks for t ≈ 3e-17, below the round-off
        // of a row value of 0.15 (weights 1e19-1e20). A complementarity test
        // relative to the largest multiplier avoids the edge but left the
        // constrained lemniscate reference's SQP unconverged (FMA on or
        // off); a fix must keep the QPs the SQP relies on as tight.
        self.solve_inline::<false>(qp, solution)
    }

    /// The solve; `FMA` fuses the multiply-adds of the factorisation (only
    /// from a function compiled with the `fma` feature, else `mul_add` is a
    /// library call).
    #[inline(always)]
    fn solve_inline<const FMA: bool>(
        &mut self,
        qp: &OcpQp<NX, NU>,
        solution: &mut OcpQpSolution<NX, NU>,
    ) -> Result<QpStats, QpError> {
        if let Some(e) = &self.settings_error {
            return Err(QpError::Setup(e.clone()));
        }
        if qp.dims != self.dims {
            return Err(QpError::Setup(format!(
                "QP dimensions {:?} differ from the engine's {:?}",
                qp.dims, self.dims
            )));
        }
        qp.check_shapes()?;
        solution.check_shapes(&self.dims)?;
        // A hot start is for the QP checked last time with a new x0.
        if self.hot && self.warm {
            check_block("x0", None, &[qp.x0.as_slice()])?;
        } else {
            qp.check_values()?;
            for k in 0..self.dims.n {
                self.a_pattern[k].find(&qp.A[k]);
                self.b_pattern[k].find(&qp.B[k]);
                transpose_into(&mut self.a_t[k], &qp.A[k]);
            }
        }
        self.factorizations = 0;
        self.load_bounds(qp, !(self.hot && self.warm));
        self.check_bound_order()?;
        if self.settings.warm_start && self.warm && self.hot {
            self.warm = false;
            self.hot = false;
            if let Some(stats) = self.hot_step::<FMA>(qp, solution) {
                return Ok(stats);
            }
            // Go on from where the roll-out got to, lifted off the boundary
            // as a warm start is.
            self.warm = true;
            self.lift_off_boundary();
        } else if self.settings.warm_start && self.warm {
            self.factorized = false;
            self.initialize_warm();
        } else {
            self.factorized = false;
            self.initialize::<FMA>(qp)?;
        }
        let started_warm = self.settings.warm_start && self.warm;
        self.warm = false;
        self.hot = false;
        match self.iterate::<FMA>(qp, solution) {
            Err(first) if started_warm => {
                // A warm or hot start next to a very different QP (a sudden
                // disturbance, an infeasible reference) can stall; the cold
                // start is the robust fallback before reporting failure.
                self.initialize::<FMA>(qp)?;
                self.iterate::<FMA>(qp, solution).map_err(|_| first)
            }
            result => result,
        }
    }

    #[inline(always)]
    fn check_bound_order(&self) -> Result<(), QpError> {
        for rows in &self.rows {
            for row in &rows.items {
                if row.lb > row.ub {
                    return Err(QpError::Infeasible);
                }
            }
        }
        Ok(())
    }
}

impl<const NX: usize, const NU: usize> QpSolver<NX, NU> for RiccatiQp<NX, NU> {
    fn name(&self) -> &'static str {
        "riccati"
    }

    fn solve(&mut self, qp: &OcpQp<NX, NU>, solution: &mut OcpQpSolution<NX, NU>) -> Result<QpStats, QpError> {
        #[cfg(target_arch = "x86_64")]
        if self.kernel == RiccatiKernel::Avx2Fma {
            // SAFETY: `kernel` is `Avx2Fma` only after `is_available` saw
            // both CPU features (in `detect` or `set_kernel`).
            return unsafe { self.solve_avx2_fma(qp, solution) };
        }
        self.solve_inline::<false>(qp, solution)
    }

    fn setups(&self) -> usize {
        1
    }

    fn supports_hot_start(&self) -> bool {
        self.settings.warm_start
    }

    fn needs_convex_stages(&self) -> bool {
        // The factorisation of R + B'PB at every stage is the test that the
        // Hessian reduced to the dynamics is positive definite.
        false
    }

    fn hot_start_next(&mut self) {
        self.hot = self.settings.warm_start && self.warm;
    }

    fn cancel_hot_start(&mut self) {
        self.hot = false;
    }

    fn warm_start_into(&self, out: &mut QpWarmStart) -> Result<(), WarmStartError> {
        self.export_warm_start(out);
        Ok(())
    }

    fn set_warm_start(&mut self, warm: &QpWarmStart) -> Result<(), WarmStartError> {
        self.restore_warm_start(warm)
    }
}

/// Reading and restoring the warm start ([`crate::warm_start`]).
impl<const NX: usize, const NU: usize> RiccatiQp<NX, NU> {
    /// Copies what the next solve starts from into `out`, reusing its
    /// memory: [`QpWarmStart::Cold`] when that solve starts cold (no
    /// successful last solve, or [`RiccatiSettings::warm_start`] off),
    /// else the last solution's dynamics multipliers and each row's slacks
    /// and multipliers. A warm-started solve sets the primal step to zero
    /// and recomputes every other quantity, so that is all it reads. A
    /// pending hot start ([`QpSolver::hot_start_next`]) is not included.
    pub fn export_warm_start(&self, out: &mut QpWarmStart) {
        if !(self.settings.warm_start && self.warm) {
            *out = QpWarmStart::Cold;
            return;
        }
        if !matches!(out, QpWarmStart::Riccati(_)) {
            *out = QpWarmStart::Riccati(RiccatiWarmStart::default());
        }
        let QpWarmStart::Riccati(w) = out else { return };
        copy_rows(&mut w.pi, self.pi.iter().map(|v| v.as_slice()));
        let copy = |dst: &mut Vec<Vec<f64>>, value: fn(&RowState) -> f64| {
            dst.resize_with(self.rows.len(), Vec::new);
            for (d, rows) in dst.iter_mut().zip(&self.rows) {
                rows.collect_into(d, value);
            }
        };
        copy(&mut w.t_l, |row| row.t_l);
        copy(&mut w.t_u, |row| row.t_u);
        copy(&mut w.lam_l, |row| row.lam_l);
        copy(&mut w.lam_u, |row| row.lam_u);
        copy(&mut w.s_l, |row| row.s_l);
        copy(&mut w.s_u, |row| row.s_u);
        copy(&mut w.nu_l, |row| row.nu_l);
        copy(&mut w.nu_u, |row| row.nu_u);
    }

    /// Restores a state of [`RiccatiQp::export_warm_start`]: the next solve
    /// then starts as the one after the export would have (cold for
    /// [`QpWarmStart::Cold`]). Withdraws a pending hot start.
    ///
    /// # Errors
    /// [`WarmStartError`] for another engine's state, a wrong number of
    /// stages or rows, or a non-finite value; the engine is unchanged then.
    pub fn restore_warm_start(&mut self, warm: &QpWarmStart) -> Result<(), WarmStartError> {
        let w = match warm {
            QpWarmStart::Cold => {
                (self.warm, self.hot, self.factorized) = (false, false, false);
                return Ok(());
            }
            QpWarmStart::Riccati(w) => w,
        };
        let n = self.dims.n;
        check_rows("pi", &w.pi, n, |_| NX)?;
        for (what, field) in w.fields() {
            check_rows(what, field, n + 1, |k| self.rows[k].len())?;
        }
        for (k, v) in self.pi.iter_mut().enumerate() {
            v.as_mut_slice().copy_from_slice(&w.pi[k]);
        }
        for (k, rows) in self.rows.iter_mut().enumerate() {
            for (r, row) in rows.items.iter_mut().enumerate() {
                (row.t_l, row.t_u, row.lam_l, row.lam_u) = (w.t_l[k][r], w.t_u[k][r], w.lam_l[k][r], w.lam_u[k][r]);
                (row.s_l, row.s_u, row.nu_l, row.nu_u) = (w.s_l[k][r], w.s_u[k][r], w.nu_l[k][r], w.nu_u[k][r]);
            }
        }
        (self.warm, self.hot, self.factorized) = (true, false, false);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A matrix with about a third of its entries zero (deterministic).
    fn sparse<const R: usize, const C: usize>(seed: u64) -> SMatrix<f64, R, C> {
        let mut state = seed;
        SMatrix::from_fn(|_, _| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            if u < 0.35 { 0.0 } else { 2.0 * u - 1.3 }
        })
    }

    fn check_product<const M: usize, const K: usize, const N: usize>(seed: u64) {
        let (a, b) = (sparse::<M, K>(seed), sparse::<K, N>(seed + 1));
        let mut pattern = Pattern::new::<K, N>();
        pattern.find(&b);
        let mut c = SMatrix::<f64, M, N>::zeros();
        gemm_pattern::<false, M, K, N>(&mut c, &a, &b, &pattern, false);
        let error = (c - a * b).amax();
        assert!(error <= 1e-12, "K = {K}: sparse product off by {error:e}");
        let mut accumulated = c;
        gemm_pattern::<false, M, K, N>(&mut accumulated, &a, &b, &pattern, true);
        let error = (accumulated - 2.0 * (a * b)).amax();
        assert!(error <= 1e-12, "K = {K}: accumulated product off by {error:e}");
    }

    #[test]
    fn sparse_products_match_dense_ones_below_and_above_64_rows() {
        check_product::<5, 13, 4>(1);
        check_product::<13, 13, 13>(2);
        check_product::<3, 64, 2>(3);
        // More rows than one mask word holds.
        check_product::<4, 70, 3>(4);
        check_product::<2, 129, 2>(5);
    }
}
