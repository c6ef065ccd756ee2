//! Clarabel as an engine for the structured QP: the general-purpose
//! interior-point solver, and the oracle that tests the fast engines.
//!
//! The QP is assembled once into Clarabel's form `min ½z'Pz + c'z` s.t.
//! `Az + s = b`, `s ∈ {0}^me × R+^mi`, over `z = [x_0, u_0, x_1, u_1, …, x_N]`,
//! keeping every structural entry of the dense stage blocks (explicit zeros
//! included) so that later QPs only overwrite values with `update_P/A/q/b`.
//! As in acados' Clarabel interface, presolve is off (it would drop rows and
//! forbid updates). Only finite bounds become rows; when the set of finite
//! bounds changes, the solver is rebuilt (counted in [`QpSolver::setups`]).
//! A soft side becomes one more variable `s >= 0` after the stage
//! variables, in its row (`v - s <= ub`, `-v - s <= -lb`), with its
//! penalties on the diagonal of `P` and in `c`.
#![allow(non_snake_case)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

use super::{OcpQp, OcpQpSolution, QpError, QpSolver, QpStats, SoftRow};
use crate::model::all_finite;
use crate::warm_start::{QpWarmStart, WarmStartError};

/// Settings of the Clarabel engine.
#[derive(Debug, Clone)]
pub struct ClarabelSettings {
    /// Clarabel's own settings; `presolve_enable` and
    /// `input_sparse_dropzeros` are forced off.
    pub clarabel: DefaultSettings<f64>,
    /// Rebuild the solver for every QP instead of updating its data (for
    /// measuring what the in-place update saves).
    pub rebuild_every_solve: bool,
}

impl Default for ClarabelSettings {
    fn default() -> Self {
        Self {
            clarabel: DefaultSettings {
                verbose: false,
                max_iter: 100,
                tol_gap_abs: 1e-12,
                tol_gap_rel: 1e-12,
                tol_feas: 1e-12,
                tol_ktratio: 1e-8,
                ..DefaultSettings::default()
            },
            rebuild_every_solve: false,
        }
    }
}

/// Row indices of the inequality rows of one stage; `None` for infinite bounds.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
struct StageRows {
    ubu: Vec<Option<usize>>,
    lbu: Vec<Option<usize>>,
    ubx: Vec<Option<usize>>,
    lbx: Vec<Option<usize>>,
    ug: Vec<Option<usize>>,
    lg: Vec<Option<usize>>,
    soft: Vec<SoftSide>,
}

/// The slack variable of one finite side of a soft row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SoftSide {
    /// Position in the stage's soft vectors.
    index: usize,
    upper: bool,
    /// The inequality row it relaxes.
    row: usize,
    /// Its variable (column) and the row of `s >= 0`.
    var: usize,
    nonneg_row: usize,
}

/// The Clarabel engine; see the module docs.
pub struct ClarabelQp<const NX: usize, const NU: usize> {
    settings: ClarabelSettings,
    solver: Option<DefaultSolver<f64>>,
    rows: Vec<StageRows>,
    n_eq: usize,
    n_ineq: usize,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    a_rows: Vec<usize>,
    a_colptr: Vec<usize>,
    c_vec: Vec<f64>,
    b_vec: Vec<f64>,
    setups: usize,
}

impl<const NX: usize, const NU: usize> core::fmt::Debug for ClarabelQp<NX, NU> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ClarabelQp").field("n_eq", &self.n_eq).field("n_ineq", &self.n_ineq).finish()
    }
}

const fn stage_vars<const NX: usize, const NU: usize>() -> usize {
    NX + NU
}

fn finite_rows(values: impl Iterator<Item = f64>, next: &mut usize) -> Vec<Option<usize>> {
    values
        .map(|v| {
            v.is_finite().then(|| {
                *next += 1;
                *next - 1
            })
        })
        .collect()
}

impl<const NX: usize, const NU: usize> ClarabelQp<NX, NU> {
    /// An engine with the given settings; the solver is built at the first QP.
    #[must_use]
    pub fn new(settings: ClarabelSettings) -> Self {
        let mut settings = settings;
        settings.clarabel.presolve_enable = false;
        settings.clarabel.input_sparse_dropzeros = false;
        Self {
            settings,
            solver: None,
            rows: Vec::new(),
            n_eq: 0,
            n_ineq: 0,
            p_vals: Vec::new(),
            a_vals: Vec::new(),
            a_rows: Vec::new(),
            a_colptr: Vec::new(),
            c_vec: Vec::new(),
            b_vec: Vec::new(),
            setups: 0,
        }
    }

    /// Row layout of the inequalities for the finite bounds of `qp`, then
    /// the slack variables of the soft sides and their rows `s >= 0`.
    fn layout(qp: &OcpQp<NX, NU>, n_eq: usize) -> (Vec<StageRows>, usize) {
        let n = qp.horizon();
        let mut next = n_eq;
        let mut rows = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let mut stage = StageRows::default();
            if k < n {
                stage.ubu = finite_rows(qp.ubu[k].iter().copied(), &mut next);
                stage.lbu = finite_rows(qp.lbu[k].iter().copied(), &mut next);
            }
            if k > 0 {
                stage.ubx = finite_rows(qp.ubx[k].iter().copied(), &mut next);
                stage.lbx = finite_rows(qp.lbx[k].iter().copied(), &mut next);
            }
            stage.ug = finite_rows(qp.ug[k].iter().copied(), &mut next);
            stage.lg = finite_rows(qp.lg[k].iter().copied(), &mut next);
            rows.push(stage);
        }
        let mut var = n * stage_vars::<NX, NU>() + NX;
        for (k, stage) in rows.iter_mut().enumerate() {
            for (index, soft) in qp.dims.soft_rows(k).enumerate() {
                // Indices were checked against the dimensions by `check_shapes`.
                let (lower, upper) = match soft {
                    SoftRow::Input(j) => (stage.lbu[j], stage.ubu[j]),
                    SoftRow::State(b) => (stage.lbx[b], stage.ubx[b]),
                    SoftRow::General(g) => (stage.lg[g], stage.ug[g]),
                };
                for (side, upper) in [(lower, false), (upper, true)] {
                    if let Some(row) = side {
                        stage.soft.push(SoftSide { index, upper, row, var, nonneg_row: next });
                        var += 1;
                        next += 1;
                    }
                }
            }
        }
        (rows, next - n_eq)
    }

    /// Number of slack variables of the current layout.
    fn slack_count(&self) -> usize {
        self.rows.iter().map(|stage| stage.soft.len()).sum()
    }

    /// Walks the non-zeros of A column by column (rows ascending), calling
    /// `visit(Some((row, value)))` per entry and `visit(None)` after each
    /// column; the same walk gives the structure and the values.
    fn walk_a(&self, qp: &OcpQp<NX, NU>, mut visit: impl FnMut(Option<(usize, f64)>)) {
        macro_rules! emit {
            ($row:expr, $value:expr) => {
                visit(Some(($row, $value)))
            };
        }
        let n = qp.horizon();
        let dyn_row = |k: usize, i: usize| NX + k * NX + i;
        for k in 0..=n {
            let rows = &self.rows[k];
            for j in 0..NX {
                // x_k[j]: the row that defines it (x0 or dynamics k-1) ...
                emit!(if k == 0 { j } else { dyn_row(k - 1, j) }, 1.0);
                // ... the dynamics of stage k ...
                if k < n {
                    for i in 0..NX {
                        emit!(dyn_row(k, i), -qp.A[k][(i, j)]);
                    }
                }
                // ... its bounds (position of j in idxbx) ...
                if let Some(pos) = qp.dims.idxbx.iter().position(|&i| i == j) {
                    if let Some(row) = rows.ubx.get(pos).copied().flatten() {
                        emit!(row, 1.0);
                    }
                    if let Some(row) = rows.lbx.get(pos).copied().flatten() {
                        emit!(row, -1.0);
                    }
                }
                // ... and the general constraints of stage k.
                for (g, row) in rows.ug.iter().enumerate() {
                    if let Some(row) = row {
                        emit!(*row, qp.C[k][(g, j)]);
                    }
                }
                for (g, row) in rows.lg.iter().enumerate() {
                    if let Some(row) = row {
                        emit!(*row, -qp.C[k][(g, j)]);
                    }
                }
                visit(None);
            }
            if k == n {
                break;
            }
            for j in 0..NU {
                for i in 0..NX {
                    emit!(dyn_row(k, i), -qp.B[k][(i, j)]);
                }
                if let Some(row) = rows.ubu[j] {
                    emit!(row, 1.0);
                }
                if let Some(row) = rows.lbu[j] {
                    emit!(row, -1.0);
                }
                for (g, row) in rows.ug.iter().enumerate() {
                    if let Some(row) = row {
                        emit!(*row, qp.D[k][(g, j)]);
                    }
                }
                for (g, row) in rows.lg.iter().enumerate() {
                    if let Some(row) = row {
                        emit!(*row, -qp.D[k][(g, j)]);
                    }
                }
                visit(None);
            }
        }
        // Slack columns, in variable order: the relaxed row, then `s >= 0`.
        for side in self.rows.iter().flat_map(|stage| &stage.soft) {
            emit!(side.row, -1.0);
            emit!(side.nonneg_row, -1.0);
            visit(None);
        }
    }

    /// Upper triangle of the block-diagonal Hessian, column by column.
    fn fill_p(&mut self, qp: &OcpQp<NX, NU>) {
        self.p_vals.clear();
        let n = qp.horizon();
        for k in 0..n {
            // H_k = [[Q, S'], [S, R]] over (x_k, u_k)
            let h = |i: usize, j: usize| match (i < NX, j < NX) {
                (true, true) => qp.Q[k][(i, j)],
                (true, false) => qp.S[k][(j - NX, i)],
                (false, true) => qp.S[k][(i - NX, j)],
                (false, false) => qp.R[k][(i - NX, j - NX)],
            };
            for j in 0..stage_vars::<NX, NU>() {
                for i in 0..=j {
                    self.p_vals.push(h(i, j));
                }
            }
        }
        for j in 0..NX {
            for i in 0..=j {
                self.p_vals.push(qp.Q[n][(i, j)]);
            }
        }
        for (k, stage) in self.rows.iter().enumerate() {
            for side in &stage.soft {
                let big_z = if side.upper { &qp.Zu } else { &qp.Zl };
                self.p_vals.push(big_z[k][side.index]);
            }
        }
    }

    fn p_matrix(&self, n: usize) -> CscMatrix<f64> {
        let nz = stage_vars::<NX, NU>();
        let mut colptr = vec![0];
        let mut rowval = Vec::with_capacity(self.p_vals.len());
        for k in 0..=n {
            let (off, width) = (k * nz, if k < n { nz } else { NX });
            for j in 0..width {
                rowval.extend(off..=off + j);
                colptr.push(rowval.len());
            }
        }
        let first_slack = n * nz + NX;
        let nvar = first_slack + self.slack_count();
        for var in first_slack..nvar {
            rowval.push(var);
            colptr.push(rowval.len());
        }
        CscMatrix::new(nvar, nvar, colptr, rowval, self.p_vals.clone())
    }

    fn fill_vectors(&mut self, qp: &OcpQp<NX, NU>) {
        let n = qp.horizon();
        self.c_vec.clear();
        for k in 0..n {
            self.c_vec.extend(qp.q[k].iter());
            self.c_vec.extend(qp.r[k].iter());
        }
        self.c_vec.extend(qp.q[n].iter());
        for (k, stage) in self.rows.iter().enumerate() {
            for side in &stage.soft {
                let z = if side.upper { &qp.zu } else { &qp.zl };
                self.c_vec.push(z[k][side.index]);
            }
        }
        self.b_vec.clear();
        self.b_vec.resize(self.n_eq + self.n_ineq, 0.0);
        self.b_vec[..NX].copy_from_slice(qp.x0.as_slice());
        for k in 0..n {
            self.b_vec[NX + k * NX..NX + (k + 1) * NX].copy_from_slice(qp.b[k].as_slice());
        }
        for (k, rows) in self.rows.iter().enumerate() {
            let mut put = |rows: &[Option<usize>], values: &[f64], sign: f64| {
                for (row, v) in rows.iter().zip(values) {
                    if let Some(row) = row {
                        self.b_vec[*row] = sign * v;
                    }
                }
            };
            if k < n {
                put(&rows.ubu, qp.ubu[k].as_slice(), 1.0);
                put(&rows.lbu, qp.lbu[k].as_slice(), -1.0);
            }
            put(&rows.ug, qp.ug[k].as_slice(), 1.0);
            put(&rows.lg, qp.lg[k].as_slice(), -1.0);
            if k > 0 {
                put(&rows.ubx, qp.ubx[k].as_slice(), 1.0);
                put(&rows.lbx, qp.lbx[k].as_slice(), -1.0);
            }
        }
    }

    fn setup(&mut self, qp: &OcpQp<NX, NU>) -> Result<(), QpError> {
        let n = qp.horizon();
        self.n_eq = NX + n * NX;
        (self.rows, self.n_ineq) = Self::layout(qp, self.n_eq);
        self.fill_p(qp);
        let (mut rows, mut vals, mut colptr) = (Vec::new(), Vec::new(), vec![0]);
        self.walk_a(qp, |entry| match entry {
            None => colptr.push(rows.len()),
            Some((r, v)) => {
                rows.push(r);
                vals.push(v);
            }
        });
        self.a_rows = rows;
        self.a_vals = vals;
        self.a_colptr = colptr;
        self.fill_vectors(qp);
        let nvar = n * stage_vars::<NX, NU>() + NX + self.slack_count();
        let a = CscMatrix::new(
            self.n_eq + self.n_ineq,
            nvar,
            self.a_colptr.clone(),
            self.a_rows.clone(),
            self.a_vals.clone(),
        );
        let cones = [SupportedConeT::ZeroConeT(self.n_eq), SupportedConeT::NonnegativeConeT(self.n_ineq)];
        let p = self.p_matrix(n);
        let solver = DefaultSolver::new(&p, &self.c_vec, &a, &self.b_vec, &cones, self.settings.clarabel.clone())
            .map_err(|e| QpError::Setup(e.to_string()))?;
        self.solver = Some(solver);
        self.setups += 1;
        Ok(())
    }

    fn update(&mut self, qp: &OcpQp<NX, NU>) -> Result<(), QpError> {
        self.fill_p(qp);
        let mut vals = core::mem::take(&mut self.a_vals);
        vals.clear();
        self.walk_a(qp, |entry| {
            if let Some((_, v)) = entry {
                vals.push(v);
            }
        });
        self.a_vals = vals;
        self.fill_vectors(qp);
        let solver = self.solver.as_mut().ok_or_else(|| QpError::Setup("no solver".into()))?;
        let err = |e: clarabel::solver::DataUpdateError| QpError::Setup(e.to_string());
        solver.update_P(&self.p_vals).map_err(err)?;
        solver.update_A(&self.a_vals).map_err(err)?;
        solver.update_q(&self.c_vec).map_err(err)?;
        solver.update_b(&self.b_vec).map_err(err)?;
        Ok(())
    }

    fn unpack(&self, qp: &OcpQp<NX, NU>, sol: &mut OcpQpSolution<NX, NU>) {
        let n = qp.horizon();
        let Some(solver) = self.solver.as_ref() else { return };
        let (x, z) = (&solver.solution.x, &solver.solution.z);
        let nz = stage_vars::<NX, NU>();
        for k in 0..=n {
            sol.x[k].copy_from_slice(&x[k * nz..k * nz + NX]);
            if k < n {
                sol.u[k].copy_from_slice(&x[k * nz + NX..(k + 1) * nz]);
                for i in 0..NX {
                    sol.pi[k][i] = -z[NX + k * NX + i];
                }
            }
        }
        let dual = |row: &Option<usize>| row.map_or(0.0, |r| z[r]);
        for (k, rows) in self.rows.iter().enumerate() {
            if k < n {
                for j in 0..NU {
                    sol.lam_ubu[k][j] = dual(&rows.ubu[j]);
                    sol.lam_lbu[k][j] = dual(&rows.lbu[j]);
                }
            }
            for g in 0..qp.dims.general_rows(k) {
                sol.lam_ug[k][g] = dual(&rows.ug[g]);
                sol.lam_lg[k][g] = dual(&rows.lg[g]);
            }
            for v in [&mut sol.sl[k], &mut sol.su[k], &mut sol.lam_sl[k], &mut sol.lam_su[k]] {
                v.fill(0.0);
            }
            for side in &rows.soft {
                let (slack, multiplier) = if side.upper {
                    (&mut sol.su[k], &mut sol.lam_su[k])
                } else {
                    (&mut sol.sl[k], &mut sol.lam_sl[k])
                };
                slack[side.index] = x[side.var];
                multiplier[side.index] = z[side.nonneg_row];
            }
            for b in 0..qp.dims.idxbx.len() {
                sol.lam_ubx[k][b] = if k > 0 { dual(&rows.ubx[b]) } else { 0.0 };
                sol.lam_lbx[k][b] = if k > 0 { dual(&rows.lbx[b]) } else { 0.0 };
            }
        }
    }
}

impl<const NX: usize, const NU: usize> QpSolver<NX, NU> for ClarabelQp<NX, NU> {
    fn name(&self) -> &'static str {
        "clarabel"
    }

    fn solve(&mut self, qp: &OcpQp<NX, NU>, solution: &mut OcpQpSolution<NX, NU>) -> Result<QpStats, QpError> {
        qp.check_shapes()?;
        solution.check_shapes(&qp.dims)?;
        qp.check_values()?;
        let n_eq = NX + qp.horizon() * NX;
        let pattern_changed = self.solver.is_none() || Self::layout(qp, n_eq).0 != self.rows;
        // With slack columns, Clarabel 0.11.1's in-place update keeps the
        // equilibration of the first QP and then converges to a point 7e-6
        // away from the optimum (measured on the soft quadrotor OCP, the same
        // with 1e-16 tolerances; exact with equilibration off or a rebuild).
        // Clarabel is the reference engine here: correctness over setup time.
        let rebuilt = pattern_changed || self.settings.rebuild_every_solve || qp.dims.has_soft_rows();
        if rebuilt {
            self.setup(qp)?;
        } else {
            self.update(qp)?;
        }
        let solver = self.solver.as_mut().ok_or_else(|| QpError::Setup("no solver".into()))?;
        solver.solve();
        let iterations = solver.solution.iterations as usize;
        let status = solver.solution.status;
        match status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => return Err(QpError::Infeasible),
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => return Err(QpError::Unbounded),
            SolverStatus::MaxIterations => return Err(QpError::MaxIterations(iterations)),
            other => return Err(QpError::Numerical(format!("Clarabel status {other:?}"))),
        }
        if !(all_finite(&solver.solution.x) && all_finite(&solver.solution.z)) {
            return Err(QpError::Numerical("Clarabel returned a non-finite solution".into()));
        }
        self.unpack(qp, solution);
        solution.set_exact_slacks(qp);
        Ok(QpStats { iterations, factorizations: iterations, rebuilt })
    }

    fn setups(&self) -> usize {
        self.setups
    }

    /// Clarabel has no warm start (each QP starts from its own initial
    /// point), but after its first QP it updates its data in place and
    /// keeps that QP's scaling (equilibration), internal state that cannot
    /// be exported: then this fails. It is [`QpWarmStart::Cold`] before the
    /// first QP, with [`ClarabelSettings::rebuild_every_solve`] and on QPs
    /// with soft rows (rebuilt every time).
    fn warm_start_into(&self, out: &mut QpWarmStart) -> Result<(), WarmStartError> {
        let rebuilds = self.settings.rebuild_every_solve || self.rows.iter().any(|r| !r.soft.is_empty());
        if self.solver.is_some() && !rebuilds {
            return Err(WarmStartError::Engine {
                engine: "clarabel",
                reason: "updates its data in place and keeps the scaling of its first QP, which cannot be exported (use rebuild_every_solve for repeatable solves)".into(),
            });
        }
        *out = QpWarmStart::Cold;
        Ok(())
    }

    /// Accepts [`QpWarmStart::Cold`] only: the next QP builds the solver
    /// anew, as a new engine's first one does.
    fn set_warm_start(&mut self, warm: &QpWarmStart) -> Result<(), WarmStartError> {
        match warm {
            QpWarmStart::Cold => {
                self.solver = None;
                Ok(())
            }
            QpWarmStart::Riccati(_) => Err(WarmStartError::Engine {
                engine: "clarabel",
                reason: "has no warm start; this one is the Riccati engine's".into(),
            }),
        }
    }
}
