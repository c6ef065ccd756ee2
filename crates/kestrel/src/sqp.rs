//! Gauss-Newton SQP and SQP-RTI for multiple-shooting OCPs.
//!
//! One iteration linearises the dynamics with the generated RK4
//! sensitivities around the current iterate `(x_k, u_k)`, builds the
//! structured QP in the step `(dx, du)`, solves it and takes the step. The
//! cost is linear least squares, so its Gauss-Newton Hessian is exact and
//! constant. Convergence is measured by acados' four KKT residuals
//! (inf-norms of stationarity, equality, inequality and complementarity).
//!
//! RTI (Diehl et al., "Real-time optimization for large scale nonlinear
//! processes", 2001/2005) splits one iteration into [`Solver::prepare`],
//! which linearises before the state is known, and [`Solver::feedback`],
//! which solves the QP once `x̂` is measured. The solver shifts its own
//! warm start ([`Solver::shift`]).
#![allow(non_snake_case)]

use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::cost::{CostKernels, CostValues, ResidualValues};
use crate::error::ModelError;
use crate::hessian::Convexifier;
use crate::model::{CostKind, Kernels, Model, PathConstraintValues, StepSensitivities};
use crate::ocp::{CostScratch, Ocp, OcpError, check_finite};
#[cfg(feature = "clarabel")]
use crate::qp::clarabel::{ClarabelQp, ClarabelSettings};
use crate::qp::riccati::{RiccatiQp, RiccatiSettings};
use crate::qp::{OcpQp, OcpQpSolution, QpError, QpSolver, QpStats, SoftRow};
use crate::warm_start::{WarmStart, WarmStartError, check_rows, copy_rows};

/// Which Hessian of the Lagrangian the QP subproblems use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HessianApproximation {
    /// The cost's curvature only: `Jᵀ W J` for least squares (exact for a
    /// linear residual), the cost's own Hessian for a general cost. Always
    /// convex for least squares; converges linearly when multipliers are large.
    GaussNewton,
    /// The cost's Hessian plus the curvature of the dynamics and of the path
    /// constraints weighted by their multipliers (second-order kernels of the
    /// model), each stage block mirrored into a convex one where it is not
    /// (see [`crate::hessian`]).
    Exact,
    /// Gauss-Newton while it converges, the exact Hessian for the rest of a
    /// [`Solver::solve`] once it stalls: when three SQP iterations have not
    /// reduced the largest KKT residual tenfold (Gauss-Newton cycles or
    /// converges only linearly when bounds with large multipliers are
    /// active). The real-time iteration keeps Gauss-Newton. On a model
    /// without second-order kernels, or with an engine that needs convex
    /// stage blocks ([`QpSolver::needs_convex_stages`]: Clarabel, whose
    /// mirrored blocks converge no faster than Gauss-Newton), this is
    /// Gauss-Newton. The default.
    #[default]
    Adaptive,
}

/// Settings of the SQP driver.
#[derive(Debug, Clone, PartialEq)]
pub struct SqpSettings {
    /// Maximum number of SQP iterations (QPs) per [`Solver::solve`].
    pub max_iter: usize,
    /// Tolerance on the stationarity residual.
    pub tol_stat: f64,
    /// Tolerance on the dynamics and x0 residual.
    pub tol_eq: f64,
    /// Tolerance on bound violations.
    pub tol_ineq: f64,
    /// Tolerance on complementarity.
    pub tol_comp: f64,
    /// Backtracking line search on an L1 merit function. On by default:
    /// from a cold start a full step can leave the region where the
    /// linearisation means anything (the cart-pole's first QP step does);
    /// near a solution full steps pass its test and cost only the two merit
    /// evaluations. A closed loop warm-started every step may turn it off,
    /// as acados' default FIXED_STEP does.
    pub line_search: bool,
    /// Smallest step length the line search tries before accepting it anyway.
    pub min_step: f64,
    /// RTI: solve the QP speculatively in [`Solver::prepare`] for the
    /// predicted state (node 0; see [`Solver::shift_with_prediction`]), so
    /// that [`Solver::feedback`] only corrects it for the measured one (used
    /// with engines that hot-start, i.e. Riccati, where the correction is a
    /// forward roll-out without factorisation). The feedback result is the
    /// QP solution for the measured state either way; the speculative solve
    /// moves work out of the feedback, not out of the control step.
    pub speculative_prepare: bool,
    /// Wall-clock budget of one [`Solver::solve`]: no new iteration starts
    /// once it is spent (at least one is taken), and the solve returns its
    /// current iterate with [`SqpStatus::TimeLimit`]. `None`: no budget.
    pub time_limit: Option<Duration>,
    /// The Hessian of the QP subproblems.
    pub hessian: HessianApproximation,
    /// The smallest curvature a convexified stage block keeps in any
    /// direction (its eigenvalues become `max(|λ|, min_curvature)`).
    pub min_curvature: f64,
    /// Levenberg-Marquardt damping `λ ≥ 0`, acados' `levenberg_marquardt`:
    /// `h_k λ` is added to the diagonal of stage `k`'s Hessian block (states
    /// and inputs) and `λ` to the terminal one. It shortens every QP step
    /// without moving the solution SQP converges to (more slowly); real-time
    /// iterations, one damped step per control period, then lag the
    /// optimum. Use the smallest `λ` that stops RTI from oscillating where
    /// the cost leaves a direction almost flat (the README's robust-flight
    /// section). 0 (the default) is off.
    pub levenberg_marquardt: f64,
}

impl Default for SqpSettings {
    /// The line search, tolerances 1e-6, at most 100 iterations, the
    /// adaptive Hessian: Gauss-Newton, which converges only
    /// linearly when many inputs saturate (acados needs 89 iterations on the
    /// saturated reference vector) and can cycle from a cold start, hands
    /// over to the exact Hessian when it stalls.
    fn default() -> Self {
        Self {
            max_iter: 100,
            tol_stat: 1e-6,
            tol_eq: 1e-6,
            tol_ineq: 1e-6,
            tol_comp: 1e-6,
            line_search: true,
            min_step: 1.0 / 64.0,
            speculative_prepare: true,
            time_limit: None,
            hessian: HessianApproximation::Adaptive,
            min_curvature: 1e-6,
            levenberg_marquardt: 0.0,
        }
    }
}

impl SqpSettings {
    /// All four tolerances set to `tol`.
    #[must_use]
    pub fn with_tolerance(mut self, tol: f64) -> Self {
        (self.tol_stat, self.tol_eq, self.tol_ineq, self.tol_comp) = (tol, tol, tol, tol);
        self
    }

    /// Checks the settings.
    ///
    /// # Errors
    /// [`SolverError::Settings`] naming the field.
    pub fn validate(&self) -> Result<(), SolverError> {
        let tols = [
            ("tol_stat", self.tol_stat),
            ("tol_eq", self.tol_eq),
            ("tol_ineq", self.tol_ineq),
            ("tol_comp", self.tol_comp),
        ];
        for (name, tol) in tols {
            if !(tol.is_finite() && tol > 0.0) {
                return Err(SolverError::Settings(format!("`{name}` must be positive and finite, got {tol}")));
            }
        }
        if self.time_limit.is_some_and(|limit| limit.is_zero()) {
            return Err(SolverError::Settings("`time_limit` must be positive (or None for no budget)".into()));
        }
        if !(self.min_curvature.is_finite() && self.min_curvature > 0.0) {
            return Err(SolverError::Settings(format!(
                "`min_curvature` must be positive and finite, got {}",
                self.min_curvature
            )));
        }
        if !(self.levenberg_marquardt.is_finite() && self.levenberg_marquardt >= 0.0) {
            return Err(SolverError::Settings(format!(
                "`levenberg_marquardt` must be finite and non-negative, got {}",
                self.levenberg_marquardt
            )));
        }
        if !(self.min_step > 0.0 && self.min_step <= 1.0) {
            return Err(SolverError::Settings(format!("`min_step` must be in (0, 1], got {}", self.min_step)));
        }
        Ok(())
    }
}

/// Errors of a solve. The solver stays usable after each of them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SolverError {
    /// Problem data was rejected.
    #[error(transparent)]
    Ocp(#[from] OcpError),
    /// A generated kernel failed or produced non-finite values.
    #[error("model evaluation failed at stage {stage}: {source}")]
    Model {
        /// Shooting interval.
        stage: usize,
        /// The kernel error.
        source: ModelError,
    },
    /// The QP subproblem failed.
    #[error("QP subproblem failed at SQP iteration {iteration}: {source}")]
    Qp {
        /// SQP iteration (0-based).
        iteration: usize,
        /// What the engine reported.
        source: QpError,
    },
    /// Invalid settings.
    #[error("invalid settings: {0}")]
    Settings(String),
    /// Wrong dimension of a user-supplied vector.
    #[error("`{what}` has length {got}, expected {expected}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SqpStatus {
    /// All four residuals are within tolerance.
    Converged,
    /// The iteration limit was reached; the iterate is usable.
    MaxIterations,
    /// The wall-clock budget ([`SqpSettings::time_limit`]) was spent before
    /// convergence; the iterate is usable.
    TimeLimit,
    /// One RTI iteration was taken (no convergence test).
    RtiStep,
}

/// acados' four KKT residuals (inf-norms).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Residuals {
    /// Gradient of the Lagrangian.
    pub stat: f64,
    /// Dynamics defects and `x_0 − x̂`.
    pub eq: f64,
    /// Bound violations.
    pub ineq: f64,
    /// Complementarity products.
    pub comp: f64,
}

impl Residuals {
    /// The largest of the four.
    #[must_use]
    pub fn max(&self) -> f64 {
        self.stat.max(self.eq).max(self.ineq).max(self.comp)
    }
}

/// Wall-clock time per phase of one solve.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// Sensitivities, QP assembly and residuals.
    pub linearization: Duration,
    /// QP engine.
    pub qp: Duration,
    /// Whole call.
    pub total: Duration,
}

/// Statistics of one call to [`Solver::solve`], [`Solver::prepare`] or
/// [`Solver::feedback`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// How it ended.
    pub status: SqpStatus,
    /// QPs solved.
    pub sqp_iterations: usize,
    /// Interior-point iterations summed over those QPs.
    pub qp_iterations: usize,
    /// Factorisations of the QPs' Newton systems, the bulk of a QP's cost
    /// (fewer than `qp_iterations` when a hot-started feedback reused the
    /// factorisation of [`Solver::prepare`]).
    pub qp_factorizations: usize,
    /// The shortest step length taken (1 with full steps; below 1 when the
    /// line search backtracked).
    pub shortest_step: f64,
    /// Residuals at the last linearisation point.
    pub residuals: Residuals,
    /// The SQP iteration from which the QPs carried the exact Hessian:
    /// 0 with [`HessianApproximation::Exact`], the iteration where
    /// Gauss-Newton stalled with [`HessianApproximation::Adaptive`], `None`
    /// when every QP was Gauss-Newton.
    pub exact_hessian_from: Option<usize>,
    /// Time per phase.
    pub timings: Timings,
}

/// Multiple-shooting Gauss-Newton SQP / RTI solver for model `M`.
///
/// Owns every buffer it needs; after construction a solve allocates only
/// inside the QP engine (Clarabel allocates; the Riccati engine does not).
pub struct Solver<M, const NX: usize, const NU: usize, const NP: usize> {
    kernels: Kernels<M, NX, NU, NP>,
    ocp: Ocp<NX, NU, NP>,
    settings: SqpSettings,
    engine: Box<dyn QpSolver<NX, NU>>,
    qp: OcpQp<NX, NU>,
    step: OcpQpSolution<NX, NU>,
    /// Multipliers of the current iterate.
    mult: OcpQpSolution<NX, NU>,
    x: Vec<SVector<f64, NX>>,
    u: Vec<SVector<f64, NU>>,
    sens: StepSensitivities<NX, NU>,
    /// The line search's trial point and cost work vectors.
    trial_x: Vec<SVector<f64, NX>>,
    trial_u: Vec<SVector<f64, NU>>,
    /// Where each node moves in a shift on a non-uniform grid.
    shift_plan: Vec<(usize, f64)>,
    cost_scratch: CostScratch,
    /// The path constraints at one point, and the price of the soft ones at
    /// the last linearisation point.
    constraint_values: PathConstraintValues,
    constraint_price: f64,
    /// A declared cost's kernels and the work buffers of its terms and of
    /// the exact Hessian; the value of its nonlinear terms at the last
    /// linearisation point.
    cost_kernels: Option<CostKernels<NX, NU, NP>>,
    curvature: Curvature<NX, NU>,
    nonlinear_cost: f64,
    /// Whether the QPs carry the exact Hessian now (see [`HessianApproximation`]).
    exact_hessian: bool,
    prepared: bool,
    last_residuals: Residuals,
}

impl<M, const NX: usize, const NU: usize, const NP: usize> core::fmt::Debug for Solver<M, NX, NU, NP> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Solver")
            .field("horizon", &self.ocp.horizon())
            .field("engine", &self.engine.name())
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

impl<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize> Solver<M, NX, NU, NP> {
    /// A solver for `ocp` with QP engine `engine`. The initial guess is
    /// `x_k = x̂`, `u_k = 0`; set a better one with [`Solver::set_initial_guess`].
    ///
    /// # Errors
    /// Invalid settings, or kernels that do not match the model.
    pub fn new(
        ocp: Ocp<NX, NU, NP>,
        settings: SqpSettings,
        engine: Box<dyn QpSolver<NX, NU>>,
    ) -> Result<Self, SolverError> {
        settings.validate()?;
        let kernels = Kernels::new().map_err(|source| SolverError::Model { stage: 0, source })?;
        let nh = ocp.dims().nh;
        if nh > 0 && ocp.constraint_rows() != M::CONSTRAINTS {
            return Err(SolverError::Settings(format!(
                "the OCP uses {nh} path-constraint rows that are not those of model `{}`",
                M::NAME
            )));
        }
        let cost_kernels = match ocp.declared_cost() {
            Some(def) if !M::COSTS.iter().any(|c| c.name == def.name && c.kind == def.kind) => {
                return Err(SolverError::Settings(format!(
                    "the OCP's cost `{}` is not one declared with model `{}`",
                    def.name,
                    M::NAME
                )));
            }
            Some(def) => Some(CostKernels::new(def).map_err(|source| SolverError::Model { stage: 0, source })?),
            None => None,
        };
        check_hessian_kernels(&settings, &kernels)?;
        let exact_hessian = settings.hessian == HessianApproximation::Exact;
        let dims = ocp.dims().qp_dims();
        let mut qp = OcpQp::new(dims.clone());
        copy_general_constraints(&mut qp, &ocp);
        let n = ocp.horizon();
        let x0 = *ocp.x0();
        Ok(Self {
            kernels,
            settings,
            engine,
            qp,
            step: OcpQpSolution::new(&dims),
            mult: OcpQpSolution::new(&dims),
            x: vec![x0; n + 1],
            u: vec![SVector::zeros(); n],
            sens: StepSensitivities::default(),
            trial_x: vec![SVector::zeros(); n + 1],
            trial_u: vec![SVector::zeros(); n],
            shift_plan: vec![(0, 0.0); n + 1],
            cost_scratch: ocp.cost_scratch(),
            constraint_values: PathConstraintValues::new(ocp.dims().nh, NX, NU),
            constraint_price: 0.0,
            curvature: Curvature::new(ocp.dims()),
            cost_kernels,
            nonlinear_cost: 0.0,
            exact_hessian,
            prepared: false,
            last_residuals: Residuals::default(),
            ocp,
        })
    }

    /// A solver with the Clarabel QP engine (crate feature `clarabel`).
    ///
    /// # Errors
    /// As [`Solver::new`].
    #[cfg(feature = "clarabel")]
    pub fn with_clarabel(ocp: Ocp<NX, NU, NP>, settings: SqpSettings) -> Result<Self, SolverError> {
        Self::new(ocp, settings, Box::new(ClarabelQp::<NX, NU>::new(ClarabelSettings::default())))
    }

    /// A solver with the structured Riccati interior-point engine (fast path,
    /// no allocation while solving).
    ///
    /// # Errors
    /// As [`Solver::new`].
    pub fn with_riccati(ocp: Ocp<NX, NU, NP>, settings: SqpSettings) -> Result<Self, SolverError> {
        Self::with_riccati_settings(ocp, settings, RiccatiSettings::default())
    }

    /// A solver with the Riccati engine and its own settings, e.g.
    /// [`RiccatiSettings::realtime`] for a control loop.
    ///
    /// # Errors
    /// As [`Solver::new`], and [`SolverError::Settings`] for invalid `qp` settings.
    pub fn with_riccati_settings(
        ocp: Ocp<NX, NU, NP>,
        settings: SqpSettings,
        qp: RiccatiSettings,
    ) -> Result<Self, SolverError> {
        qp.validate().map_err(|e| SolverError::Settings(format!("Riccati engine: {e}")))?;
        let dims = ocp.dims().qp_dims();
        Self::new(ocp, settings, Box::new(RiccatiQp::<NX, NU>::new(dims, qp)))
    }

    /// The problem data, to read.
    #[must_use]
    pub fn ocp(&self) -> &Ocp<NX, NU, NP> {
        &self.ocp
    }

    /// The problem data, to change between solves (references, weights,
    /// bounds, parameters, x̂). Changing the general constraint matrices
    /// here has effect at the next [`Solver::prepare`] or [`Solver::solve`].
    pub fn ocp_mut(&mut self) -> &mut Ocp<NX, NU, NP> {
        self.invalidate_prepared();
        &mut self.ocp
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &SqpSettings {
        &self.settings
    }

    /// Replaces the settings. They take effect at the next linearisation:
    /// an RTI step already prepared keeps the QP it was prepared with.
    ///
    /// # Errors
    /// [`SolverError::Settings`]; the old settings are kept.
    pub fn set_settings(&mut self, settings: SqpSettings) -> Result<(), SolverError> {
        settings.validate()?;
        check_hessian_kernels(&settings, &self.kernels)?;
        self.exact_hessian = settings.hessian == HessianApproximation::Exact;
        self.settings = settings;
        Ok(())
    }

    /// The QP engine's name.
    #[must_use]
    pub fn engine_name(&self) -> &'static str {
        self.engine.name()
    }

    /// How many times the QP engine built its solver from scratch.
    #[must_use]
    pub fn qp_setups(&self) -> usize {
        self.engine.setups()
    }

    /// State trajectory of the current iterate, k = 0..N.
    #[must_use]
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.x
    }

    /// Input trajectory of the current iterate, k = 0..N-1.
    #[must_use]
    pub fn inputs(&self) -> &[SVector<f64, NU>] {
        &self.u
    }

    /// The first input: what a controller applies.
    #[must_use]
    pub fn u0(&self) -> &SVector<f64, NU> {
        &self.u[0]
    }

    /// Residuals at the last linearisation.
    #[must_use]
    pub fn residuals(&self) -> Residuals {
        self.last_residuals
    }

    /// The objective (acados' convention) at the current iterate. The soft
    /// path constraints' price and a declared cost's nonlinear terms are
    /// those of the last linearisation, which is the iterate itself after
    /// [`Solver::solve`].
    #[must_use]
    pub fn cost(&self) -> f64 {
        let linear = self.ocp.linear_cost_with(&self.x, &self.u, &mut CostScratch::default());
        linear + self.nonlinear_cost + self.constraint_price
    }

    /// Sets the initial guess; the multipliers are reset to zero.
    ///
    /// # Errors
    /// Wrong lengths or non-finite entries.
    pub fn set_initial_guess(&mut self, xs: &[SVector<f64, NX>], us: &[SVector<f64, NU>]) -> Result<(), SolverError> {
        let n = self.ocp.horizon();
        if xs.len() != n + 1 {
            return Err(SolverError::Dimension { what: "state guess", expected: n + 1, got: xs.len() });
        }
        if us.len() != n {
            return Err(SolverError::Dimension { what: "input guess", expected: n, got: us.len() });
        }
        for (k, x) in xs.iter().enumerate() {
            check_finite("state guess", Some(k), x.as_slice())?;
        }
        for (k, u) in us.iter().enumerate() {
            check_finite("input guess", Some(k), u.as_slice())?;
        }
        self.x.copy_from_slice(xs);
        self.u.copy_from_slice(us);
        self.reset_multipliers();
        self.invalidate_prepared();
        Ok(())
    }

    /// Sets every node to `x` and every input to `u` (e.g. hover).
    ///
    /// # Errors
    /// Non-finite entries.
    pub fn set_constant_guess(&mut self, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> Result<(), SolverError> {
        let n = self.ocp.horizon();
        let xs = vec![*x; n + 1];
        let us = vec![*u; n];
        self.set_initial_guess(&xs, &us)
    }

    fn reset_multipliers(&mut self) {
        let m = &mut self.mult;
        m.pi.iter_mut().for_each(|v| v.fill(0.0));
        m.lam_lbu.iter_mut().chain(m.lam_ubu.iter_mut()).for_each(|v| v.fill(0.0));
        m.lam_lbx.iter_mut().chain(m.lam_ubx.iter_mut()).for_each(|v| v.fill(0.0));
        m.lam_lg.iter_mut().chain(m.lam_ug.iter_mut()).for_each(|v| v.fill(0.0));
    }

    /// Shifts the iterate forward in time by `dt` for the next control step:
    /// node k becomes the linear interpolation at `t_k + dt`, the last node
    /// (and input) is held. `dt = h` moves stage k+1 to k exactly; on a
    /// non-uniform grid ([`Ocp::with_steps`]) the interpolation is on that
    /// grid, so `dt = h_0` moves node 1 to node 0 exactly.
    ///
    /// # Errors
    /// `dt` negative or not finite.
    pub fn shift(&mut self, dt: f64) -> Result<(), SolverError> {
        if !(dt.is_finite() && dt >= 0.0) {
            return Err(SolverError::Settings(format!("shift `dt` must be finite and >= 0, got {dt}")));
        }
        let n = self.ocp.horizon();
        if dt > 0.0 && self.ocp.is_uniform() {
            let theta = dt / self.ocp.step(0);
            let source = |k: usize, len: usize| {
                let (whole, frac) = split_shift(theta, len);
                (k.saturating_add(whole), frac)
            };
            shift_iterate(&mut self.x, &mut self.u, &mut self.mult, n, source);
        } else if dt > 0.0 {
            plan_grid_shift(self.ocp.steps(), dt, &mut self.shift_plan);
            let plan = &self.shift_plan;
            shift_iterate(&mut self.x, &mut self.u, &mut self.mult, n, |k: usize, _| plan[k]);
        }
        self.invalidate_prepared();
        Ok(())
    }

    /// [`Solver::shift`], except that node 0 becomes the model's prediction
    /// of the state at `t_0 + dt`: node 0 integrated over `dt` with input
    /// `u_0` held, which is where the plant gets to if the model is right.
    /// That is a better guess of the next measured state than the
    /// interpolation between nodes 0 and 1, and it is the state the
    /// speculative QP of [`Solver::prepare`] is solved for, so the RTI
    /// feedback then has less to correct. For `dt` beyond one interval
    /// (`dt > h_0`) it is the plain shift.
    ///
    /// # Errors
    /// As [`Solver::shift`], and [`SolverError::Model`] when the model
    /// fails on node 0; the iterate is unchanged then.
    pub fn shift_with_prediction(&mut self, dt: f64) -> Result<(), SolverError> {
        let predicted = if dt > 0.0 && dt <= self.ocp.step(0) {
            let p = *self.ocp.parameters(0);
            let x = self
                .kernels
                .rk4(&self.x[0], &self.u[0], &p, dt)
                .map_err(|source| SolverError::Model { stage: 0, source })?;
            Some(x)
        } else {
            None
        };
        self.shift(dt)?;
        if let Some(x) = predicted {
            self.x[0] = x;
        }
        Ok(())
    }

    /// Forgets the preparation: the data or the iterate changed, so the
    /// next QP is not the prepared one with a new x̂, and the engine must
    /// not hot-start it.
    fn invalidate_prepared(&mut self) {
        self.prepared = false;
        self.engine.cancel_hot_start();
    }

    /// Linearises stage `k` into the QP (dynamics, cost gradient, bounds).
    fn linearize_stage(&mut self, k: usize) -> Result<(), SolverError> {
        let (x, u) = (self.x[k], self.u[k]);
        let p = *self.ocp.parameters(k);
        self.kernels
            .rk4_sensitivities_into(&x, &u, &p, self.ocp.step(k), &mut self.sens)
            .map_err(|source| SolverError::Model { stage: k, source })?;
        let qp = &mut self.qp;
        qp.A[k] = self.sens.a;
        qp.B[k] = self.sens.b;
        qp.b[k] = self.sens.x_next - self.x[k + 1];
        let blocks = self.ocp.cost_blocks(k);
        qp.Q[k] = blocks.Q;
        qp.S[k] = blocks.S;
        qp.R[k] = blocks.R;
        (qp.q[k], qp.r[k]) = self.ocp.stage_gradient(k, &x, &u);
        let (lbu, ubu) = self.ocp.input_bounds(k);
        qp.lbu[k] = lbu - u;
        qp.ubu[k] = ubu - u;
        let ng = self.ocp.dims().ng;
        if ng > 0 {
            let (c, d) = self.ocp.general_constraints();
            let (lg, ug) = self.ocp.general_bounds(k);
            for g in 0..ng {
                let value = general_row_value(c, d, g, &x, &u);
                qp.lg[k][g] = lg[g] - value;
                qp.ug[k][g] = ug[g] - value;
            }
        }
        if self.ocp.dims().nh > 0 {
            self.linearize_constraints(k)?;
        }
        self.add_stage_curvature(k, &x, &u, &p)
    }

    /// Whether stage blocks get more than the constant Gauss-Newton blocks
    /// of a linear least-squares cost.
    fn has_curvature_terms(&self) -> bool {
        self.exact_hessian || !self.ocp.cost_is_linear()
    }

    /// A declared cost's nonlinear stage term (value into `nonlinear_cost`,
    /// gradient and Hessian into the QP) and, with the exact Hessian, the
    /// curvature of the dynamics and of the path constraints at stage `k`.
    fn add_stage_curvature(
        &mut self,
        k: usize,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        p: &SVector<f64, NP>,
    ) -> Result<(), SolverError> {
        if !self.has_curvature_terms() {
            return Ok(());
        }
        let exact = self.exact_hessian;
        let h = self.ocp.step(k);
        let model = |source| SolverError::Model { stage: k, source };
        let (qp, cv) = (&mut self.qp, &mut self.curvature);
        cv.load_stage(&qp.Q[k], &qp.S[k], &qp.R[k]);
        let mut convexify = exact;
        if let Some(ck) = self.cost_kernels.as_mut().filter(|ck| !ck.def().stage_is_linear()) {
            match ck.def().kind {
                CostKind::LeastSquares => {
                    ck.residual_into(x, u, p, &mut cv.residual).map_err(model)?;
                    // v = h W (y − yref): the gradient is Jᵀv, the cost ½ h rᵀWr.
                    self.nonlinear_cost +=
                        weigh_residual(&mut cv.residual.y, &mut cv.weighted, self.ocp.yref(k), self.ocp.weight(k), h);
                    let (dydx, dydu) = (&cv.residual.dydx, &cv.residual.dydu);
                    qp.q[k].gemv_tr(1.0, dydx, &cv.weighted, 1.0);
                    qp.r[k].gemv_tr(1.0, dydu, &cv.weighted, 1.0);
                    cv.add_gauss_newton(self.ocp.weight(k), h);
                    if exact {
                        ck.residual_hessian_into(x, u, p, &cv.weighted, &mut cv.term).map_err(model)?;
                        cv.block += &cv.term;
                    }
                }
                CostKind::General => {
                    ck.general_into(x, u, p, &mut cv.general).map_err(model)?;
                    self.nonlinear_cost += h * cv.general.value;
                    qp.q[k].axpy(h, &cv.general.dldx, 1.0);
                    qp.r[k].axpy(h, &cv.general.dldu, 1.0);
                    cv.block.zip_apply(&cv.general.hess, |a, b| *a += h * b);
                    convexify = true;
                }
            }
        }
        if exact {
            self.kernels.dynamics_hessian_into(x, u, p, h, &self.mult.pi[k], &mut cv.term).map_err(model)?;
            cv.block += &cv.term;
            let (first, nh) = (self.ocp.dims().ng, self.ocp.dims().nh);
            if nh > 0 {
                for i in 0..nh {
                    cv.mu[i] = self.mult.lam_ug[k][first + i] - self.mult.lam_lg[k][first + i];
                }
                if cv.mu.iter().any(|&m| m != 0.0) {
                    self.kernels.constraint_hessian_into(x, u, p, cv.mu.as_slice(), &mut cv.term).map_err(model)?;
                    cv.block += &cv.term;
                }
            }
        }
        if convexify && self.engine.needs_convex_stages() {
            cv.convexifier.convexify(&mut cv.block, self.settings.min_curvature);
        }
        cv.store_stage(&mut qp.Q[k], &mut qp.S[k], &mut qp.R[k]);
        Ok(())
    }

    /// The terminal counterpart of [`Solver::add_stage_curvature`], at x_N
    /// with the last stage's parameters.
    fn add_terminal_curvature(&mut self) -> Result<(), SolverError> {
        if !self.has_curvature_terms() {
            return Ok(());
        }
        let n = self.ocp.horizon();
        let exact = self.exact_hessian;
        let (x, p) = (self.x[n], *self.ocp.parameters(n - 1));
        let model = |source| SolverError::Model { stage: n, source };
        let (qp, cv) = (&mut self.qp, &mut self.curvature);
        cv.block_e.copy_from(&qp.Q[n]);
        let mut convexify = exact;
        if let Some(ck) = self.cost_kernels.as_mut().filter(|ck| !ck.def().terminal_is_linear()) {
            match ck.def().kind {
                CostKind::LeastSquares => {
                    ck.terminal_residual_into(&x, &p, &mut cv.residual_e).map_err(model)?;
                    let (yref_e, w_e) = (self.ocp.yref_e(), self.ocp.terminal_weight());
                    self.nonlinear_cost += weigh_residual(&mut cv.residual_e.y, &mut cv.weighted_e, yref_e, w_e, 1.0);
                    qp.q[n].gemv_tr(1.0, &cv.residual_e.dydx, &cv.weighted_e, 1.0);
                    cv.wjx_e.gemm(1.0, self.ocp.terminal_weight(), &cv.residual_e.dydx, 0.0);
                    cv.block_e.gemm_tr(1.0, &cv.residual_e.dydx, &cv.wjx_e, 1.0);
                    if exact {
                        ck.terminal_residual_hessian_into(&x, &p, &cv.weighted_e, &mut cv.term_e).map_err(model)?;
                        cv.block_e += &cv.term_e;
                    }
                }
                CostKind::General => {
                    ck.general_terminal_into(&x, &p, &mut cv.general_e).map_err(model)?;
                    self.nonlinear_cost += cv.general_e.value;
                    qp.q[n] += cv.general_e.dldx;
                    cv.block_e += &cv.general_e.hess;
                    convexify = true;
                }
            }
        }
        let nh = self.ocp.dims().nh;
        if exact && nh > 0 {
            for i in 0..nh {
                cv.mu[i] = self.mult.lam_ug[n][i] - self.mult.lam_lg[n][i];
            }
            if cv.mu.iter().any(|&m| m != 0.0) {
                let u = SVector::zeros();
                self.kernels.constraint_hessian_into(&x, &u, &p, cv.mu.as_slice(), &mut cv.term).map_err(model)?;
                cv.block_e += cv.term.view((0, 0), (NX, NX));
            }
        }
        if convexify && self.engine.needs_convex_stages() {
            cv.convexifier_e.convexify(&mut cv.block_e, self.settings.min_curvature);
        }
        qp.Q[n].copy_from(&cv.block_e);
        Ok(())
    }

    /// The path constraints of stage `k` (k = N: the terminal rows, with
    /// u = 0, on which they do not depend) into the QP's rows after the
    /// linear ones, and their soft price at the iterate.
    fn linearize_constraints(&mut self, k: usize) -> Result<(), SolverError> {
        let (x, u) = (self.x[k], self.u.get(k).copied());
        let first = self.evaluate_constraints(k, &x, u.as_ref())?;
        let (qp, n, cv) = (&mut self.qp, self.ocp.horizon(), &self.constraint_values);
        let (lh, uh) = self.ocp.constraint_bounds(k);
        for i in 0..cv.h.len() {
            let row = first + i;
            for j in 0..NX {
                qp.C[k][(row, j)] = cv.dhdx[(i, j)];
            }
            if k < n {
                for j in 0..NU {
                    qp.D[k][(row, j)] = cv.dhdu[(i, j)];
                }
            }
            qp.lg[k][row] = lh[i] - cv.h[i];
            qp.ug[k][row] = uh[i] - cv.h[i];
        }
        self.constraint_price += constraint_price(&self.ocp, k, first, &cv.h);
        Ok(())
    }

    /// The path constraints at stage `k` into `constraint_values`: at
    /// `(x, u, p_k)` for k < N, at the terminal state with u = 0 (terminal
    /// rows do not depend on it) and the last stage's parameters. Returns
    /// the QP row of the first one (after the `ng` linear rows, or 0 at N).
    fn evaluate_constraints(
        &mut self,
        k: usize,
        x: &SVector<f64, NX>,
        u: Option<&SVector<f64, NU>>,
    ) -> Result<usize, SolverError> {
        let n = self.ocp.horizon();
        let (u, p, first) = match u {
            Some(u) if k < n => (*u, *self.ocp.parameters(k), self.ocp.dims().ng),
            _ => (SVector::zeros(), *self.ocp.parameters(n - 1), 0),
        };
        self.kernels
            .constraints_into(x, &u, &p, &mut self.constraint_values)
            .map_err(|source| SolverError::Model { stage: k, source })?;
        Ok(first)
    }

    fn linearize_state_bounds(&mut self, k: usize) {
        let (lbx, ubx) = self.ocp.state_bounds(k);
        for (b, &i) in self.qp.dims.idxbx.iter().enumerate() {
            self.qp.lbx[k][b] = lbx[b] - self.x[k][i];
            self.qp.ubx[k][b] = ubx[b] - self.x[k][i];
        }
    }

    /// Builds the whole QP at the current iterate (everything but x̂).
    fn linearize(&mut self) -> Result<(), SolverError> {
        let n = self.ocp.horizon();
        self.constraint_price = 0.0;
        self.nonlinear_cost = 0.0;
        // The general rows may have changed through `ocp_mut()` since the
        // last linearisation (the path-constraint rows follow them).
        copy_general_constraints(&mut self.qp, &self.ocp);
        if self.ocp.dims().nh > 0 {
            self.linearize_constraints(n)?;
        }
        for k in 0..n {
            self.linearize_stage(k)?;
        }
        for k in 1..=n {
            self.linearize_state_bounds(k);
        }
        for k in 0..=n {
            for (i, p) in self.ocp.soft_penalties(k).iter().enumerate() {
                (self.qp.zl[k][i], self.qp.zu[k][i]) = (p.l1_lower, p.l1_upper);
                (self.qp.Zl[k][i], self.qp.Zu[k][i]) = (p.l2_lower, p.l2_upper);
            }
        }
        self.qp.Q[n] = *self.ocp.terminal_cost_block();
        self.qp.q[n] = self.ocp.terminal_gradient(&self.x[n]);
        self.add_terminal_curvature()?;
        self.add_levenberg_marquardt();
        self.qp.x0 = self.ocp.x0() - self.x[0];
        Ok(())
    }

    /// [`SqpSettings::levenberg_marquardt`] on the diagonals of the stage
    /// blocks (scaled by each interval, as acados does) and of the terminal
    /// block. After the curvature terms, so that a convexified block stays
    /// convex.
    fn add_levenberg_marquardt(&mut self) {
        let lambda = self.settings.levenberg_marquardt;
        if lambda == 0.0 {
            return;
        }
        let n = self.ocp.horizon();
        let qp = &mut self.qp;
        for k in 0..n {
            let damping = lambda * self.ocp.step(k);
            for i in 0..NX {
                qp.Q[k][(i, i)] += damping;
            }
            for i in 0..NU {
                qp.R[k][(i, i)] += damping;
            }
        }
        for i in 0..NX {
            qp.Q[n][(i, i)] += lambda;
        }
    }

    /// acados' residuals at the current iterate from the linearised QP
    /// (whose bounds hold the slacks `lb − v` and `ub − v`).
    fn compute_residuals(&self) -> Residuals {
        let (qp, m, n) = (&self.qp, &self.mult, self.ocp.horizon());
        let mut res = Residuals { eq: qp.x0.amax(), ..Residuals::default() };
        let soft = &qp.dims.soft;
        let bound = |lb: f64, ub: f64, lam_lb: f64, lam_ub: f64, soft: bool, res: &mut Residuals| {
            // lb, ub are (bound − value): violated when lb > 0 or ub < 0.
            // A soft row's violation is its slack, priced in the cost; its
            // complementarity is with the relaxed row, `max(value − bound, 0)`.
            let (lb, ub) = if soft { (lb.min(0.0), ub.max(0.0)) } else { (lb, ub) };
            res.ineq = res.ineq.max(lb).max(-ub);
            if lb.is_finite() {
                res.comp = res.comp.max((lam_lb * lb).abs());
            }
            if ub.is_finite() {
                res.comp = res.comp.max((lam_ub * ub).abs());
            }
        };
        for k in 0..=n {
            let mut gx = qp.q[k];
            if k < n {
                res.eq = res.eq.max(qp.b[k].amax());
                gx += transpose_times(&qp.A[k], &m.pi[k]);
                let mut gu = qp.r[k] + transpose_times(&qp.B[k], &m.pi[k]) + m.lam_ubu[k] - m.lam_lbu[k];
                for j in 0..NU {
                    let is_soft = soft.input.contains(&j);
                    bound(qp.lbu[k][j], qp.ubu[k][j], m.lam_lbu[k][j], m.lam_ubu[k][j], is_soft, &mut res);
                }
                for g in 0..qp.dims.ng {
                    let dlam = m.lam_ug[k][g] - m.lam_lg[k][g];
                    for j in 0..NU {
                        gu[j] += qp.D[k][(g, j)] * dlam;
                    }
                }
                res.stat = res.stat.max(gu.amax());
            }
            // The general rows' state part and bounds: the stage's rows, or
            // the terminal ones at k = N.
            let soft_general = if k < n { &soft.general } else { &soft.general_e };
            for g in 0..qp.dims.general_rows(k) {
                let dlam = m.lam_ug[k][g] - m.lam_lg[k][g];
                for j in 0..NX {
                    gx[j] += qp.C[k][(g, j)] * dlam;
                }
                let is_soft = soft_general.contains(&g);
                bound(qp.lg[k][g], qp.ug[k][g], m.lam_lg[k][g], m.lam_ug[k][g], is_soft, &mut res);
            }
            if k > 0 {
                gx -= m.pi[k - 1];
                for (b, &i) in qp.dims.idxbx.iter().enumerate() {
                    gx[i] += m.lam_ubx[k][b] - m.lam_lbx[k][b];
                    let is_soft = soft.state.contains(&b);
                    bound(qp.lbx[k][b], qp.ubx[k][b], m.lam_lbx[k][b], m.lam_ubx[k][b], is_soft, &mut res);
                }
                // x_0 is fixed by x0 = x̂, whose multiplier absorbs its gradient.
                res.stat = res.stat.max(gx.amax());
            }
            // The slacks' stationarity `z + Z s − λ − ν` and `ν s`, at the
            // slack the iterate needs, `s = max(bound − value, 0)`.
            if !qp.dims.has_soft_rows() {
                continue;
            }
            for (i, row) in qp.dims.soft_rows(k).enumerate() {
                let ((lb, ub), (lam_l, lam_u)) = (qp.soft_bounds(k, row), m.row_multipliers(k, row));
                if lb.is_finite() {
                    let s = lb.max(0.0);
                    res.stat = res.stat.max((qp.zl[k][i] + qp.Zl[k][i] * s - lam_l - m.lam_sl[k][i]).abs());
                    res.comp = res.comp.max((m.lam_sl[k][i] * s).abs());
                }
                if ub.is_finite() {
                    let s = (-ub).max(0.0);
                    res.stat = res.stat.max((qp.zu[k][i] + qp.Zu[k][i] * s - lam_u - m.lam_su[k][i]).abs());
                    res.comp = res.comp.max((m.lam_su[k][i] * s).abs());
                }
            }
        }
        res
    }

    /// Directional derivative of the soft rows' price along the QP step,
    /// bounded from above through the QP's slacks: along the step the
    /// violation stays below `s + α (s_qp − s)` (the QP's slack covers the
    /// linearised row), and the price is convex in it.
    fn soft_slope(&self) -> f64 {
        let (qp, step) = (&self.qp, &self.step);
        let mut slope = 0.0;
        if !qp.dims.has_soft_rows() {
            return slope;
        }
        for k in 0..=qp.horizon() {
            for (i, row) in qp.dims.soft_rows(k).enumerate() {
                let (lb, ub) = qp.soft_bounds(k, row);
                if lb.is_finite() {
                    let s = lb.max(0.0);
                    slope += (qp.zl[k][i] + qp.Zl[k][i] * s) * (step.sl[k][i] - s);
                }
                if ub.is_finite() {
                    let s = (-ub).max(0.0);
                    slope += (qp.zu[k][i] + qp.Zu[k][i] * s) * (step.su[k][i] - s);
                }
            }
        }
        slope
    }

    fn converged(&self, r: &Residuals) -> bool {
        let s = &self.settings;
        r.stat <= s.tol_stat && r.eq <= s.tol_eq && r.ineq <= s.tol_ineq && r.comp <= s.tol_comp
    }

    fn solve_qp(&mut self, iteration: usize) -> Result<QpStats, SolverError> {
        match self.engine.solve(&self.qp, &mut self.step) {
            // Stage blocks left as they are, and not convex where the engine
            // checks: mirror them and solve once more.
            Err(QpError::NotConvex { .. }) if self.has_curvature_terms() && !self.engine.needs_convex_stages() => {
                self.convexify_stages();
                self.engine.cancel_hot_start();
                self.engine.solve(&self.qp, &mut self.step)
            }
            other => other,
        }
        .map_err(|source| SolverError::Qp { iteration, source })
    }

    /// Mirrors every stage block of the QP into a convex one (see
    /// [`crate::hessian`]).
    fn convexify_stages(&mut self) {
        let (qp, cv, n) = (&mut self.qp, &mut self.curvature, self.ocp.horizon());
        for k in 0..n {
            cv.load_stage(&qp.Q[k], &qp.S[k], &qp.R[k]);
            cv.convexifier.convexify(&mut cv.block, self.settings.min_curvature);
            cv.store_stage(&mut qp.Q[k], &mut qp.S[k], &mut qp.R[k]);
        }
        cv.block_e.copy_from(&qp.Q[n]);
        cv.convexifier_e.convexify(&mut cv.block_e, self.settings.min_curvature);
        qp.Q[n].copy_from(&cv.block_e);
    }

    /// Applies the QP step with length `alpha`; multipliers move to the QP's.
    fn apply_step(&mut self, alpha: f64) {
        let n = self.ocp.horizon();
        for k in 0..=n {
            self.x[k] += self.step.x[k] * alpha;
        }
        for k in 0..n {
            self.u[k] += self.step.u[k] * alpha;
        }
        let (m, s) = (&mut self.mult, &self.step);
        let blend = |a: &mut [f64], b: &[f64]| a.iter_mut().zip(b).for_each(|(a, b)| *a += alpha * (b - *a));
        for k in 0..n {
            blend(m.pi[k].as_mut_slice(), s.pi[k].as_slice());
            blend(m.lam_lbu[k].as_mut_slice(), s.lam_lbu[k].as_slice());
            blend(m.lam_ubu[k].as_mut_slice(), s.lam_ubu[k].as_slice());
        }
        for k in 0..=n {
            blend(m.lam_lg[k].as_mut_slice(), s.lam_lg[k].as_slice());
            blend(m.lam_ug[k].as_mut_slice(), s.lam_ug[k].as_slice());
            blend(m.lam_lbx[k].as_mut_slice(), s.lam_lbx[k].as_slice());
            blend(m.lam_ubx[k].as_mut_slice(), s.lam_ubx[k].as_slice());
            blend(m.lam_sl[k].as_mut_slice(), s.lam_sl[k].as_slice());
            blend(m.lam_su[k].as_mut_slice(), s.lam_su[k].as_slice());
        }
    }

    /// Cost `J` and infeasibility `‖defects‖₁ + ‖violations‖₁` of
    /// `(x + a dx, u + a du)`, the parts of the L1 merit; the violations are
    /// those of the input, state and general bounds.
    fn merit_parts(&mut self, alpha: f64) -> Result<(f64, f64), SolverError> {
        let n = self.ocp.horizon();
        for k in 0..=n {
            self.trial_x[k] = self.x[k] + self.step.x[k] * alpha;
        }
        for k in 0..n {
            self.trial_u[k] = self.u[k] + self.step.u[k] * alpha;
        }
        let (xs, us) = (&self.trial_x, &self.trial_u);
        // Soft rows are priced in the cost; only hard rows count here.
        let outside = |v: f64, lb: f64, ub: f64, soft: bool| {
            if soft { 0.0 } else { (lb - v).max(0.0) + (v - ub).max(0.0) }
        };
        let idxbx = &self.ocp.dims().idxbx;
        let soft = &self.ocp.dims().soft;
        let (c, d) = self.ocp.general_constraints();
        let mut infeas = (self.ocp.x0() - xs[0]).lp_norm(1);
        for k in 0..=n {
            if k > 0 {
                let (lbx, ubx) = self.ocp.state_bounds(k);
                for (b, &i) in idxbx.iter().enumerate() {
                    infeas += outside(xs[k][i], lbx[b], ubx[b], soft.state.contains(&b));
                }
            }
            if k == n {
                break;
            }
            let next = self
                .kernels
                .rk4(&xs[k], &us[k], self.ocp.parameters(k), self.ocp.step(k))
                .map_err(|source| SolverError::Model { stage: k, source })?;
            infeas += (next - xs[k + 1]).lp_norm(1);
            let (lbu, ubu) = self.ocp.input_bounds(k);
            for j in 0..NU {
                infeas += outside(us[k][j], lbu[j], ubu[j], soft.input.contains(&j));
            }
            let (lg, ug) = self.ocp.general_bounds(k);
            for g in 0..c.nrows() {
                infeas += outside(general_row_value(c, d, g, &xs[k], &us[k]), lg[g], ug[g], soft.general.contains(&g));
            }
        }
        let mut price = 0.0;
        if self.ocp.dims().nh > 0 {
            for k in 0..=n {
                let (x, u) = (self.trial_x[k], self.trial_u.get(k).copied());
                let first = self.evaluate_constraints(k, &x, u.as_ref())?;
                let (soft, cv) = (&self.ocp.dims().soft, &self.constraint_values);
                let (lh, uh) = self.ocp.constraint_bounds(k);
                let general = if k < n { &soft.general } else { &soft.general_e };
                for (i, &h) in cv.h.iter().enumerate() {
                    infeas += outside(h, lh[i], uh[i], general.contains(&(first + i)));
                }
                price += constraint_price(&self.ocp, k, first, &cv.h);
            }
        }
        let linear = self.ocp.linear_cost_with(&self.trial_x, &self.trial_u, &mut self.cost_scratch);
        Ok((linear + self.nonlinear_cost_at_trial()? + price, infeas))
    }

    /// A declared cost's nonlinear terms at the trial point.
    fn nonlinear_cost_at_trial(&mut self) -> Result<f64, SolverError> {
        let Some(ck) = self.cost_kernels.as_mut() else { return Ok(0.0) };
        let (n, cv) = (self.ocp.horizon(), &mut self.curvature);
        let mut total = 0.0;
        if !ck.def().stage_is_linear() {
            for k in 0..n {
                let (x, u, p, h) = (&self.trial_x[k], &self.trial_u[k], self.ocp.parameters(k), self.ocp.step(k));
                let model = |source| SolverError::Model { stage: k, source };
                total += match ck.def().kind {
                    CostKind::LeastSquares => {
                        ck.residual_into(x, u, p, &mut cv.residual).map_err(model)?;
                        weigh_residual(&mut cv.residual.y, &mut cv.weighted, self.ocp.yref(k), self.ocp.weight(k), h)
                    }
                    CostKind::General => {
                        ck.general_into(x, u, p, &mut cv.general).map_err(model)?;
                        h * cv.general.value
                    }
                };
            }
        }
        if !ck.def().terminal_is_linear() {
            let (x, p) = (&self.trial_x[n], self.ocp.parameters(n - 1));
            let model = |source| SolverError::Model { stage: n, source };
            total += match ck.def().kind {
                CostKind::LeastSquares => {
                    ck.terminal_residual_into(x, p, &mut cv.residual_e).map_err(model)?;
                    let (yref_e, w_e) = (self.ocp.yref_e(), self.ocp.terminal_weight());
                    weigh_residual(&mut cv.residual_e.y, &mut cv.weighted_e, yref_e, w_e, 1.0)
                }
                CostKind::General => {
                    ck.general_terminal_into(x, p, &mut cv.general_e).map_err(model)?;
                    cv.general_e.value
                }
            };
        }
        Ok(total)
    }

    fn line_search(&mut self) -> Result<f64, SolverError> {
        // The penalty must exceed every multiplier for the L1 merit to be
        // exact.
        let m = &self.step;
        let largest = |v: &[SVector<f64, NU>]| v.iter().map(|v| v.amax()).fold(0.0, f64::max);
        let largest_dyn = |v: &[DVector<f64>]| v.iter().map(|v| v.amax()).fold(0.0, f64::max);
        let mu = 1.0
            + m.pi.iter().map(|v| v.amax()).fold(0.0, f64::max)
            + largest(&m.lam_lbu).max(largest(&m.lam_ubu))
            + largest_dyn(&m.lam_lbx).max(largest_dyn(&m.lam_ubx))
            + largest_dyn(&m.lam_lg).max(largest_dyn(&m.lam_ug));
        let (cost0, infeas0) = self.merit_parts(0.0)?;
        let phi0 = cost0 + mu * infeas0;
        // Directional derivative of the merit along a step that satisfies
        // the linearised constraints: ∇J'Δz − mu·infeasibility (the QP's
        // gradients are the cost's at the iterate).
        let n = self.ocp.horizon();
        let mut slope = -mu * infeas0;
        for k in 0..n {
            slope += self.qp.q[k].dot(&self.step.x[k]) + self.qp.r[k].dot(&self.step.u[k]);
        }
        slope += self.qp.q[n].dot(&self.step.x[n]) + self.soft_slope();
        // Not a descent direction for this penalty, or a predicted decrease
        // below what the merit can resolve (near a solution the defects are
        // round-off and so is mu times their norm): a full step, as without
        // the search.
        if slope >= -1e-10 * phi0.abs() {
            return Ok(1.0);
        }
        let mut alpha = 1.0;
        while alpha > self.settings.min_step {
            let (cost, infeas) = self.merit_parts(alpha)?;
            if cost + mu * infeas <= phi0 + 1e-4 * alpha * slope {
                return Ok(alpha);
            }
            alpha *= 0.5;
        }
        Ok(alpha)
    }

    /// Solves the OCP with SQP from the current iterate until the residuals
    /// are within tolerance or `max_iter` QPs were solved.
    ///
    /// # Errors
    /// [`SolverError::Model`] or [`SolverError::Qp`]; the iterate keeps
    /// the last accepted step and the solver stays usable.
    pub fn solve(&mut self) -> Result<SolveReport, SolverError> {
        let start = Instant::now();
        self.invalidate_prepared();
        let mut timings = Timings::default();
        let (mut qp_iterations, mut qp_factorizations, mut status) = (0, 0, SqpStatus::MaxIterations);
        let mut shortest_step = 1.0f64;
        let mut iteration = 0;
        self.exact_hessian = self.settings.hessian == HessianApproximation::Exact;
        let mut exact_hessian_from = self.exact_hessian.then_some(0);
        // The largest residual of the last iterations, for the adaptive Hessian.
        let mut history = [f64::INFINITY; STALL_WINDOW];
        loop {
            let t = Instant::now();
            self.linearize()?;
            let residuals = self.compute_residuals();
            self.last_residuals = residuals;
            if self.converged(&residuals) {
                timings.linearization += t.elapsed();
                status = SqpStatus::Converged;
                break;
            }
            let oldest = history[iteration % STALL_WINDOW];
            history[iteration % STALL_WINDOW] = residuals.max();
            if self.settings.hessian == HessianApproximation::Adaptive
                && !self.exact_hessian
                && self.kernels.has_exact_hessian()
                && !self.engine.needs_convex_stages()
                && residuals.max() > STALL_PROGRESS * oldest
            {
                // Gauss-Newton stalls: the same point, linearised with the curvature.
                self.exact_hessian = true;
                exact_hessian_from = Some(iteration);
                self.linearize()?;
            }
            timings.linearization += t.elapsed();
            if iteration == self.settings.max_iter {
                break;
            }
            if iteration > 0 && self.settings.time_limit.is_some_and(|limit| start.elapsed() >= limit) {
                status = SqpStatus::TimeLimit;
                break;
            }
            let t = Instant::now();
            let stats = self.solve_qp(iteration)?;
            qp_iterations += stats.iterations;
            qp_factorizations += stats.factorizations;
            timings.qp += t.elapsed();
            let alpha = if self.settings.line_search { self.line_search()? } else { 1.0 };
            shortest_step = shortest_step.min(alpha);
            self.apply_step(alpha);
            iteration += 1;
        }
        self.invalidate_prepared();
        timings.total = start.elapsed();
        Ok(SolveReport {
            status,
            sqp_iterations: iteration,
            qp_iterations,
            qp_factorizations,
            shortest_step,
            residuals: self.last_residuals,
            exact_hessian_from,
            timings,
        })
    }

    /// RTI preparation: linearises around the current (shifted) iterate,
    /// before x̂ is known.
    ///
    /// # Errors
    /// [`SolverError::Model`]; the solver stays usable.
    pub fn prepare(&mut self) -> Result<SolveReport, SolverError> {
        let start = Instant::now();
        self.invalidate_prepared();
        self.exact_hessian = self.settings.hessian == HessianApproximation::Exact;
        self.linearize()?;
        self.last_residuals = self.compute_residuals();
        let linearization = start.elapsed();
        // Speculative QP for x̂ = x_0 (the shifted prediction): an engine that
        // can hot-start then needs only a correction once x̂ is measured. A
        // failure here is not an error: feedback solves from scratch.
        let (mut qp_time, mut qp_iterations, mut qp_factorizations) = (Duration::ZERO, 0, 0);
        if self.settings.speculative_prepare && self.engine.supports_hot_start() {
            let t = Instant::now();
            self.qp.x0.fill(0.0);
            if let Ok(stats) = self.engine.solve(&self.qp, &mut self.step) {
                qp_iterations = stats.iterations;
                qp_factorizations = stats.factorizations;
                self.engine.hot_start_next();
            }
            qp_time = t.elapsed();
        }
        self.prepared = true;
        Ok(SolveReport {
            status: SqpStatus::RtiStep,
            sqp_iterations: 0,
            qp_iterations,
            qp_factorizations,
            shortest_step: 1.0,
            residuals: self.last_residuals,
            exact_hessian_from: self.exact_hessian.then_some(0),
            timings: Timings { linearization, qp: qp_time, total: start.elapsed() },
        })
    }

    /// RTI feedback: sets `x̂ = x0`, solves the prepared QP and takes the
    /// full step. Prepares first if [`Solver::prepare`] was not called
    /// since the last change.
    ///
    /// # Errors
    /// Bad `x0`, or a model or QP failure; the iterate is unchanged then.
    pub fn feedback(&mut self, x0: &[f64]) -> Result<SolveReport, SolverError> {
        let start = Instant::now();
        self.ocp.set_x0(x0)?;
        let mut timings = Timings::default();
        // Work of a preparation done here counts in this report.
        let (mut qp_iterations, mut qp_factorizations) = (0, 0);
        if !self.prepared {
            let prepared = self.prepare()?;
            timings.linearization = prepared.timings.linearization;
            timings.qp = prepared.timings.qp;
            qp_iterations = prepared.qp_iterations;
            qp_factorizations = prepared.qp_factorizations;
        }
        self.qp.x0 = self.ocp.x0() - self.x[0];
        let t = Instant::now();
        let stats = self.solve_qp(0)?;
        timings.qp += t.elapsed();
        self.apply_step(1.0);
        self.invalidate_prepared();
        timings.total = start.elapsed();
        Ok(SolveReport {
            status: SqpStatus::RtiStep,
            sqp_iterations: 1,
            qp_iterations: qp_iterations + stats.iterations,
            qp_factorizations: qp_factorizations + stats.factorizations,
            shortest_step: 1.0,
            residuals: self.last_residuals,
            exact_hessian_from: self.exact_hessian.then_some(0),
            timings,
        })
    }
}

/// A least-squares term in place: `y` becomes `r = y − yref`, `weighted`
/// becomes `scale W r`; returns `½ rᵀ (scale W) r`. One definition for the
/// linearisation (where `weighted` is the gradient's weight) and the merit.
fn weigh_residual(
    y: &mut DVector<f64>,
    weighted: &mut DVector<f64>,
    yref: &DVector<f64>,
    w: &DMatrix<f64>,
    scale: f64,
) -> f64 {
    *y -= yref;
    weighted.gemv(scale, w, y, 0.0);
    0.5 * y.dot(weighted)
}

/// [`HessianApproximation::Adaptive`] switches to the exact Hessian when
/// the largest residual is above `STALL_PROGRESS` times its value
/// `STALL_WINDOW` iterations earlier: less than a digit in three
/// iterations. Converging Gauss-Newton steps (the benchmark's closed loop
/// takes 2 to 3) never reach the window.
const STALL_WINDOW: usize = 3;
const STALL_PROGRESS: f64 = 0.1;

/// The exact Hessian needs the model's second-order kernels.
fn check_hessian_kernels<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize>(
    settings: &SqpSettings,
    kernels: &Kernels<M, NX, NU, NP>,
) -> Result<(), SolverError> {
    if settings.hessian == HessianApproximation::Exact && !kernels.has_exact_hessian() {
        return Err(SolverError::Settings(format!(
            "the exact Hessian needs second-order kernels, which model `{}` was generated without",
            M::NAME
        )));
    }
    Ok(())
}

/// Work buffers for the stage blocks of the QP's Hessian beyond the
/// constant Gauss-Newton ones: a declared cost's nonlinear terms and the
/// exact Hessian's curvature (allocated once, sized by the OCP).
#[derive(Debug)]
struct Curvature<const NX: usize, const NU: usize> {
    /// The stage block `[Q S'; S R]` being assembled, and one kernel's term.
    block: DMatrix<f64>,
    term: DMatrix<f64>,
    /// The terminal block and one term of it.
    block_e: DMatrix<f64>,
    term_e: DMatrix<f64>,
    residual: ResidualValues,
    residual_e: ResidualValues,
    /// `h W r` (stage) and `W_e r` (terminal).
    weighted: DVector<f64>,
    weighted_e: DVector<f64>,
    /// `W dy/dx`, `W dy/du`, `W_e dy_e/dx`.
    wjx: DMatrix<f64>,
    wju: DMatrix<f64>,
    wjx_e: DMatrix<f64>,
    general: CostValues<NX, NU>,
    general_e: CostValues<NX, NU>,
    /// Multipliers of the path-constraint rows.
    mu: DVector<f64>,
    convexifier: Convexifier,
    convexifier_e: Convexifier,
}

impl<const NX: usize, const NU: usize> Curvature<NX, NU> {
    fn new(dims: &crate::ocp::OcpDims) -> Self {
        let (nw, ny, ny_e) = (NX + NU, dims.ny, dims.ny_e);
        let values = |n: usize| CostValues {
            value: 0.0,
            dldx: SVector::zeros(),
            dldu: SVector::zeros(),
            hess: DMatrix::zeros(n, n),
        };
        Self {
            block: DMatrix::zeros(nw, nw),
            term: DMatrix::zeros(nw, nw),
            block_e: DMatrix::zeros(NX, NX),
            term_e: DMatrix::zeros(NX, NX),
            residual: ResidualValues::new(ny, NX, NU),
            residual_e: ResidualValues::new(ny_e, NX, 0),
            weighted: DVector::zeros(ny),
            weighted_e: DVector::zeros(ny_e),
            wjx: DMatrix::zeros(ny, NX),
            wju: DMatrix::zeros(ny, NU),
            wjx_e: DMatrix::zeros(ny_e, NX),
            general: values(nw),
            general_e: values(NX),
            mu: DVector::zeros(dims.nh),
            convexifier: Convexifier::new(nw),
            convexifier_e: Convexifier::new(NX),
        }
    }

    fn load_stage(&mut self, q: &SMatrix<f64, NX, NX>, s: &SMatrix<f64, NU, NX>, r: &SMatrix<f64, NU, NU>) {
        let b = &mut self.block;
        b.view_mut((0, 0), (NX, NX)).copy_from(q);
        b.view_mut((NX, 0), (NU, NX)).copy_from(s);
        b.view_mut((0, NX), (NX, NU)).copy_from(&s.transpose());
        b.view_mut((NX, NX), (NU, NU)).copy_from(r);
    }

    fn store_stage(&self, q: &mut SMatrix<f64, NX, NX>, s: &mut SMatrix<f64, NU, NX>, r: &mut SMatrix<f64, NU, NU>) {
        let b = &self.block;
        q.copy_from(&b.view((0, 0), (NX, NX)));
        s.copy_from(&b.view((NX, 0), (NU, NX)));
        r.copy_from(&b.view((NX, NX), (NU, NU)));
    }

    /// `h Jᵀ W J` of the stage residual into the block, `J = [dy/dx dy/du]`.
    fn add_gauss_newton(&mut self, w: &DMatrix<f64>, h: f64) {
        let (dydx, dydu) = (&self.residual.dydx, &self.residual.dydu);
        self.wjx.gemm(1.0, w, dydx, 0.0);
        self.wju.gemm(1.0, w, dydu, 0.0);
        let b = &mut self.block;
        b.view_mut((0, 0), (NX, NX)).gemm_tr(h, dydx, &self.wjx, 1.0);
        b.view_mut((NX, 0), (NU, NX)).gemm_tr(h, dydu, &self.wjx, 1.0);
        b.view_mut((0, NX), (NX, NU)).gemm_tr(h, dydx, &self.wju, 1.0);
        b.view_mut((NX, NX), (NU, NU)).gemm_tr(h, dydu, &self.wju, 1.0);
    }
}

/// The price of the soft path-constraint rows of stage `k` at the values `h`
/// (rows `first..` of the stage's general rows).
fn constraint_price<const NX: usize, const NU: usize, const NP: usize>(
    ocp: &Ocp<NX, NU, NP>,
    k: usize,
    first: usize,
    h: &DVector<f64>,
) -> f64 {
    let dims = ocp.dims();
    if dims.soft.general.is_empty() && dims.soft.general_e.is_empty() {
        return 0.0;
    }
    let (lh, uh) = ocp.constraint_bounds(k);
    let mut price = 0.0;
    for (row, penalty) in dims.soft.at_stage(k, dims.horizon).zip(ocp.soft_penalties(k)) {
        let SoftRow::General(g) = row else { continue };
        let Some(i) = g.checked_sub(first).filter(|&i| i < h.len()) else { continue };
        let (below, above) = ((lh[i] - h[i]).max(0.0), (h[i] - uh[i]).max(0.0));
        price += penalty.l1_lower * below + 0.5 * penalty.l2_lower * below * below;
        price += penalty.l1_upper * above + 0.5 * penalty.l2_upper * above * above;
    }
    price
}

/// The OCP's general rows `C x + D u` into every stage of the QP.
fn copy_general_constraints<const NX: usize, const NU: usize, const NP: usize>(
    qp: &mut OcpQp<NX, NU>,
    ocp: &Ocp<NX, NU, NP>,
) {
    let (c, d) = ocp.general_constraints();
    let (n, ng) = (qp.horizon(), ocp.dims().ng);
    if ng == 0 {
        return;
    }
    // The first `ng` rows; the path constraints follow them.
    for (ck, dk) in qp.C[..n].iter_mut().zip(&mut qp.D) {
        ck.view_mut((0, 0), (ng, NX)).copy_from(c);
        dk.view_mut((0, 0), (ng, NU)).copy_from(d);
    }
}

/// `C[g,:] x + D[g,:] u`, general constraint row `g` at `(x, u)`.
fn general_row_value<const NX: usize, const NU: usize>(
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    g: usize,
    x: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
) -> f64 {
    (0..NX).map(|j| c[(g, j)] * x[j]).sum::<f64>() + (0..NU).map(|j| d[(g, j)] * u[j]).sum::<f64>()
}

/// Moves every node of the iterate and of its multipliers to the linear
/// interpolation `source(k, len)` gives: the node `j` and the fraction of
/// the way to node `j + 1` (`len` nodes; nodes past the end are the last).
fn shift_iterate<const NX: usize, const NU: usize>(
    x: &mut [SVector<f64, NX>],
    u: &mut [SVector<f64, NU>],
    mult: &mut OcpQpSolution<NX, NU>,
    n: usize,
    source: impl Fn(usize, usize) -> (usize, f64) + Copy,
) {
    shift_nodes(x, source);
    shift_nodes(u, source);
    shift_nodes(&mut mult.pi, source);
    shift_nodes(&mut mult.lam_lbu, source);
    shift_nodes(&mut mult.lam_ubu, source);
    for nodes in [&mut mult.lam_lbx, &mut mult.lam_ubx] {
        shift_dynamic_nodes(nodes, source);
    }
    // The general rows of stages 0..N-1; the terminal rows differ.
    for nodes in [&mut mult.lam_lg, &mut mult.lam_ug] {
        shift_dynamic_nodes(&mut nodes[..n], source);
    }
}

/// For each node k of the grid `steps` (k = 0..=N), where `t_k + dt` lies:
/// the interval `j` it falls in and the fraction of that interval, or
/// `(N, 0)` past the end.
fn plan_grid_shift(steps: &[f64], dt: f64, plan: &mut [(usize, f64)]) {
    let n = steps.len();
    for (k, entry) in plan.iter_mut().enumerate() {
        // Subtracting whole intervals keeps `dt = h_k` exact: (k + 1, 0).
        let (mut j, mut rest) = (k, dt);
        while j < n && rest >= steps[j] {
            rest -= steps[j];
            j += 1;
        }
        *entry = if j < n { (j, rest / steps[j]) } else { (n, 0.0) };
    }
}

/// [`shift_nodes`] for runtime-sized vectors, in place (no allocation):
/// node `k` reads nodes `>= k` only (the source of node `k` is never
/// earlier than `k`), so increasing `k` never reads a node already
/// overwritten.
fn shift_dynamic_nodes(nodes: &mut [DVector<f64>], source: impl Fn(usize, usize) -> (usize, f64)) {
    let len = nodes.len();
    if len == 0 {
        return;
    }
    for k in 0..len {
        let (j, frac) = source(k, len);
        let (i0, i1) = (j.min(len - 1), j.saturating_add(1).min(len - 1));
        for e in 0..nodes[k].len() {
            let value = nodes[i0][e] * (1.0 - frac) + nodes[i1][e] * frac;
            nodes[k][e] = value;
        }
    }
}

/// Whole nodes and the fraction of a shift by `theta >= 0` intervals; a
/// shift past the end (any `theta >= len`, however large) moves every node
/// to the last one, so the index arithmetic cannot overflow.
fn split_shift(theta: f64, len: usize) -> (usize, f64) {
    if theta >= len as f64 { (len, 0.0) } else { (theta.floor() as usize, theta - theta.floor()) }
}

/// Moves every node to the linear interpolation `source(k, len)` gives;
/// nodes past the end take the last node.
fn shift_nodes<T>(nodes: &mut [T], source: impl Fn(usize, usize) -> (usize, f64))
where
    T: Copy + core::ops::Mul<f64, Output = T> + core::ops::Add<Output = T>,
{
    let len = nodes.len();
    if len == 0 {
        return;
    }
    for k in 0..len {
        let (j, frac) = source(k, len);
        let (i0, i1) = (j.min(len - 1), j.saturating_add(1).min(len - 1));
        nodes[k] = nodes[i0] * (1.0 - frac) + nodes[i1] * frac;
    }
}

/// Reading and restoring the state a solve starts from ([`crate::warm_start`]).
impl<M: Model<NX, NU, NP>, const NX: usize, const NU: usize, const NP: usize> Solver<M, NX, NU, NP> {
    /// The state the next [`Solver::solve`] or RTI step starts from besides
    /// the OCP data and the settings: the iterate, its multipliers and the
    /// QP engine's warm start. Allocates; [`Solver::warm_start_into`] reuses
    /// a buffer.
    ///
    /// # Errors
    /// As [`Solver::warm_start_into`].
    pub fn warm_start(&self) -> Result<WarmStart, WarmStartError> {
        let mut out = WarmStart::default();
        self.warm_start_into(&mut out)?;
        Ok(out)
    }

    /// [`Solver::warm_start`] into `out`, reusing its memory: once `out`
    /// has this solver's shapes (after the first call), it allocates
    /// nothing.
    ///
    /// # Errors
    /// [`WarmStartError::Prepared`] between [`Solver::prepare`] and
    /// [`Solver::feedback`]; [`WarmStartError::Engine`] when the QP engine
    /// cannot export its state (Clarabel once it updates its data in
    /// place). `out` is unspecified then.
    pub fn warm_start_into(&self, out: &mut WarmStart) -> Result<(), WarmStartError> {
        if self.prepared {
            return Err(WarmStartError::Prepared);
        }
        self.engine.warm_start_into(&mut out.qp)?;
        copy_rows(&mut out.x, self.x.iter().map(|v| v.as_slice()));
        copy_rows(&mut out.u, self.u.iter().map(|v| v.as_slice()));
        let (m, w) = (&self.mult, &mut out.multipliers);
        copy_rows(&mut w.pi, m.pi.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_lbu, m.lam_lbu.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_ubu, m.lam_ubu.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_lbx, m.lam_lbx.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_ubx, m.lam_ubx.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_lg, m.lam_lg.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_ug, m.lam_ug.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_sl, m.lam_sl.iter().map(|v| v.as_slice()));
        copy_rows(&mut w.lam_su, m.lam_su.iter().map(|v| v.as_slice()));
        Ok(())
    }

    /// Restores a state read by [`Solver::warm_start`] (from this solver or
    /// another one with the same OCP dimensions and QP engine): the next
    /// solve or RTI step then computes what it would have computed after
    /// the read, given the same OCP data and settings. Forgets a
    /// preparation. Allocates nothing.
    ///
    /// # Errors
    /// [`WarmStartError::Dimension`] or [`WarmStartError::NonFinite`]
    /// naming the field, [`WarmStartError::Engine`] for another engine's
    /// state; the solver is unchanged then and stays usable.
    pub fn set_warm_start(&mut self, warm: &WarmStart) -> Result<(), WarmStartError> {
        let n = self.ocp.horizon();
        let dims = &self.qp.dims;
        let (nbx, w) = (dims.idxbx.len(), &warm.multipliers);
        check_rows("x", &warm.x, n + 1, |_| NX)?;
        check_rows("u", &warm.u, n, |_| NU)?;
        check_rows("pi", &w.pi, n, |_| NX)?;
        check_rows("lam_lbu", &w.lam_lbu, n, |_| NU)?;
        check_rows("lam_ubu", &w.lam_ubu, n, |_| NU)?;
        check_rows("lam_lbx", &w.lam_lbx, n + 1, |_| nbx)?;
        check_rows("lam_ubx", &w.lam_ubx, n + 1, |_| nbx)?;
        check_rows("lam_lg", &w.lam_lg, n + 1, |k| dims.general_rows(k))?;
        check_rows("lam_ug", &w.lam_ug, n + 1, |k| dims.general_rows(k))?;
        check_rows("lam_sl", &w.lam_sl, n + 1, |k| dims.soft_count(k))?;
        check_rows("lam_su", &w.lam_su, n + 1, |k| dims.soft_count(k))?;
        // The engine checks its part before it changes anything.
        self.engine.set_warm_start(&warm.qp)?;
        let copy = |dst: &mut [f64], src: &[f64]| dst.copy_from_slice(src);
        self.x.iter_mut().zip(&warm.x).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        self.u.iter_mut().zip(&warm.u).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        let m = &mut self.mult;
        m.pi.iter_mut().zip(&w.pi).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        m.lam_lbu.iter_mut().zip(&w.lam_lbu).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        m.lam_ubu.iter_mut().zip(&w.lam_ubu).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        for (dst, src) in [
            (&mut m.lam_lbx, &w.lam_lbx),
            (&mut m.lam_ubx, &w.lam_ubx),
            (&mut m.lam_lg, &w.lam_lg),
            (&mut m.lam_ug, &w.lam_ug),
            (&mut m.lam_sl, &w.lam_sl),
            (&mut m.lam_su, &w.lam_su),
        ] {
            dst.iter_mut().zip(src).for_each(|(d, s)| copy(d.as_mut_slice(), s));
        }
        self.invalidate_prepared();
        Ok(())
    }
}

/// `a' x` without forming `a'`: each entry is the dot product of a column
/// of `a` with `x`, summed in the order of nalgebra's `a.transpose() * x`
/// (first product, then each next one added), so the result is the same
/// to the last bit.
fn transpose_times<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, x: &SVector<f64, R>) -> SVector<f64, C> {
    let x = &x.data.0[0];
    SVector::from_fn(|c, _| {
        let column = &a.data.0[c];
        match (column.split_first(), x.split_first()) {
            (Some((a0, rest)), Some((x0, xs))) => rest.iter().zip(xs).fold(a0 * x0, |sum, (a, x)| sum + a * x),
            _ => 0.0,
        }
    })
}
