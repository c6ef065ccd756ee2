//! The closed loop of the benchmark (`[closed_loop]` of the toml, as the
//! acados anchor's `closed_loop.py` runs it):
//!
//! * the OCP at time `t` gets `x̂ =` the plant state, stage `k` reference at
//!   `t + k h`: `yref_k = [r_des, v_des, q_des, 0, 0, 0, m g, 0, 0, 0]`,
//!   terminal `[r_des(t + N h); q_des]`;
//! * the warm start is the previous solution shifted by the control period
//!   ([`Solver::shift`](kestrel::sqp::Solver::shift)); the first guess is hover
//!   at the start point;
//! * RTI: [`prepare`](kestrel::sqp::Solver::prepare) then
//!   [`feedback`](kestrel::sqp::Solver::feedback) each step; SQP:
//!   [`solve`](kestrel::sqp::Solver::solve) to the spec's tolerance;
//! * `u_0`, clipped to the input box, is held for one control period.

use std::time::Instant;

use kestrel::nalgebra::{Matrix4, Vector3, Vector4};

use crate::benchmark::{NY, QuadrotorOcpConfig};
use crate::models::quadrotor;
use crate::sim::SimError;
use crate::sim::plant::{Input, Plant, Rk4Plant, State, rest_state, tilt_cosine};
use crate::sim::scenario::Scenario;
use crate::spec::BenchmarkSpec;
use crate::trajectory::Trajectory;
use kestrel::qp::riccati::RiccatiSettings;
use kestrel::sqp::{SqpSettings, SqpStatus};

/// How the controller solves each OCP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SolverMode {
    /// Gauss-Newton SQP to the spec's tolerance (acados `SQP`).
    Sqp,
    /// One Gauss-Newton iteration per step, split into preparation and
    /// feedback (acados `SQP_RTI`).
    Rti,
}

impl SolverMode {
    /// `sqp` or `rti`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Sqp => "sqp",
            Self::Rti => "rti",
        }
    }
}

impl core::fmt::Display for SolverMode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Everything the closed loop needs besides the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopConfig {
    /// SQP or RTI.
    pub mode: SolverMode,
    /// The OCP (horizon, step, weights, bounds, nominal parameters).
    pub ocp: QuadrotorOcpConfig,
    /// Controller period (s); the input is held in between.
    pub control_period: f64,
    /// Plant integration step (s).
    pub plant_step: f64,
    /// KKT tolerance of SQP mode.
    pub sqp_tol: f64,
    /// Iteration limit of SQP mode.
    pub sqp_max_iter: usize,
    /// Position error (m) above which the run counts as lost.
    pub loss_threshold: f64,
    /// Position error (m) at which the run is stopped as diverged.
    pub divergence_threshold: f64,
    /// Inverse mixer `u -> [F1..F4]` (for the log).
    pub inverse_mixer: Matrix4<f64>,
    /// Largest thrust of one rotor (N).
    pub f_max: f64,
}

impl ClosedLoopConfig {
    /// The benchmark's closed loop: the OCP, timing and SQP settings of
    /// `spec`, loss at 0.5 m (the anchor's), divergence at 20 m.
    #[must_use]
    pub fn from_spec(spec: &BenchmarkSpec, mode: SolverMode) -> Self {
        let loss_threshold = spec.wind().map_or(0.5, |w| w.loss_threshold);
        Self {
            mode,
            ocp: QuadrotorOcpConfig::from_spec(spec),
            control_period: spec.closed_loop.control_period,
            plant_step: spec.closed_loop.plant_step,
            sqp_tol: spec.solver.sqp_tol,
            sqp_max_iter: spec.solver.sqp_max_iter,
            loss_threshold,
            divergence_threshold: 20.0,
            inverse_mixer: spec.vehicle.inverse_mixer(),
            f_max: spec.vehicle.f_max(),
        }
    }

    /// Solver settings for [`ClosedLoopConfig::mode`].
    #[must_use]
    pub fn sqp_settings(&self) -> SqpSettings {
        SqpSettings { max_iter: self.sqp_max_iter, ..SqpSettings::default() }.with_tolerance(self.sqp_tol)
    }

    /// A quadrotor solver with the Riccati QP engine (the default) for this
    /// configuration, with the engine's real-time tolerances
    /// ([`RiccatiSettings::realtime`]).
    ///
    /// # Errors
    /// [`SimError::Controller`] if the OCP or the solver cannot be built.
    pub fn riccati_solver(&self) -> Result<quadrotor::Solver, SimError> {
        let ocp = self.ocp.build().map_err(|e| SimError::Controller(e.to_string()))?;
        quadrotor::Solver::with_riccati_settings(ocp, self.sqp_settings(), RiccatiSettings::realtime())
            .map_err(|e| SimError::Controller(e.to_string()))
    }

    /// A quadrotor solver with the Clarabel QP engine for this configuration.
    ///
    /// # Errors
    /// [`SimError::Controller`] if the OCP or the solver cannot be built.
    pub fn clarabel_solver(&self) -> Result<quadrotor::Solver, SimError> {
        let ocp = self.ocp.build().map_err(|e| SimError::Controller(e.to_string()))?;
        quadrotor::Solver::with_clarabel(ocp, self.sqp_settings()).map_err(|e| SimError::Controller(e.to_string()))
    }
}

/// The plant and the reference at one control instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// Plant state.
    pub x: State,
    /// Reference position.
    pub r_ref: Vector3<f64>,
    /// Reference velocity.
    pub v_ref: Vector3<f64>,
    /// Reference attitude `(qw, qx, qy, qz)`.
    pub q_ref: Vector4<f64>,
}

impl Sample {
    /// `r - r_des`.
    #[must_use]
    pub fn position_error(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(quadrotor::state::PX) - self.r_ref
    }
}

/// How the controller's call ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// SQP converged.
    Converged,
    /// SQP stopped at its iteration limit.
    MaxIterations,
    /// One RTI iteration.
    RtiStep,
    /// The solver returned an error; the shifted guess's `u_0` was applied.
    Failed,
}

/// What happened in one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    /// Input applied for this control period (after clipping to the box).
    pub u: Input,
    /// Rotor thrusts of `u` through the inverse mixer (N).
    pub rotor: Vector4<f64>,
    /// Controller time for the step (ms, wall clock around the solver calls).
    pub solve_ms: f64,
    /// RTI preparation (ms); 0 in SQP mode.
    pub prepare_ms: f64,
    /// RTI feedback (ms); 0 in SQP mode.
    pub feedback_ms: f64,
    /// SQP iterations (QPs).
    pub sqp_iterations: usize,
    /// QP interior-point iterations, summed.
    pub qp_iterations: usize,
    /// Factorisations in the RTI feedback (0 when the hot start needed
    /// none); 0 in SQP mode.
    pub feedback_factorizations: usize,
    /// How the solver call ended.
    pub status: StepStatus,
    /// Each input at (within 1e-6 of its range of) a bound.
    pub saturated: [bool; quadrotor::NU],
    /// External force on the plant at the start of the step (N).
    pub f_ext: Vector3<f64>,
}

/// The record of one closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLog {
    /// Scenario name.
    pub scenario: String,
    /// Solver mode.
    pub mode: SolverMode,
    /// Plant name.
    pub plant: String,
    /// QP engine name.
    pub qp_engine: String,
    /// Control period (s).
    pub control_period: f64,
    /// Input bounds.
    pub lbu: [f64; quadrotor::NU],
    /// Input bounds.
    pub ubu: [f64; quadrotor::NU],
    /// Largest rotor thrust (N).
    pub f_max: f64,
    /// Position error (m) counted as lost.
    pub loss_threshold: f64,
    /// Wind magnitude in `m g`, for wind scenarios.
    pub wind_fraction: Option<f64>,
    /// Plant state and reference at `t = i * control_period`, `i = 0..=M`
    /// (fewer if the run diverged).
    pub samples: Vec<Sample>,
    /// Control step `i` acts between samples `i` and `i + 1`.
    pub steps: Vec<StepRecord>,
    /// The run was stopped: error above the divergence threshold or a
    /// non-finite state.
    pub diverged: bool,
}

/// The reference of the benchmark at time `t`: position and velocity from
/// the trajectory, attitude from its yaw.
fn reference(traj: &Trajectory, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector4<f64>) {
    let p = traj.sample(t);
    let half = 0.5 * traj.yaw();
    (p.r, p.v, Vector4::new(half.cos(), 0.0, 0.0, half.sin()))
}

/// Flies `scenario` on the `rk4` plant with the default (Riccati) solver.
///
/// # Errors
/// As [`fly`].
pub fn fly_rk4(
    config: &ClosedLoopConfig,
    scenario: &Scenario,
    on_step: impl FnMut(usize, usize),
) -> Result<RunLog, SimError> {
    let mut solver = config.riccati_solver()?;
    let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start())?;
    fly(config, scenario, &mut solver, &mut plant, on_step)
}

/// Flies `scenario` with `solver` (any QP engine, its OCP built from
/// `config.ocp`) on `plant`, which must start at the trajectory's start.
/// `on_step(i, m)` is called after each of the `m` control steps.
///
/// # Errors
/// [`SimError::Config`] for inconsistent timing or an OCP horizon that does
/// not match; [`SimError::Plant`] if the plant fails. A failing solver call
/// does not stop the run (it is recorded as [`StepStatus::Failed`]).
pub fn fly(
    config: &ClosedLoopConfig,
    scenario: &Scenario,
    solver: &mut quadrotor::Solver,
    plant: &mut dyn Plant,
    mut on_step: impl FnMut(usize, usize),
) -> Result<RunLog, SimError> {
    let dt = config.control_period;
    let h = solver.ocp().step();
    let n = solver.ocp().horizon();
    if !(dt.is_finite() && dt > 0.0) {
        return Err(SimError::Config(format!("control_period must be positive, got {dt}")));
    }
    let duration = scenario.duration;
    let m = (duration / dt).round() as usize;
    // The anchor samples the reference on the control grid, t + k h = (i + k ratio) dt,
    // when h is a multiple of dt; the same here, so that the numbers are the same to the bit.
    let ratio = (h / dt).round();
    let on_grid = ratio >= 1.0 && (ratio * dt - h).abs() < 1e-12;
    let time_at = |i: usize, k: usize| {
        if on_grid { (i as f64 + k as f64 * ratio) * dt } else { i as f64 * dt + k as f64 * h }
    };

    let traj = &scenario.trajectory;
    let hover = config.ocp.hover_input();
    let (lbu, ubu) = (config.ocp.lbu, config.ocp.ubu);
    let x_start = plant.state();
    solver
        .set_constant_guess(&rest_state(&x_start.fixed_rows::<3>(0).into_owned()), &Input::from(hover))
        .map_err(|e| SimError::Controller(e.to_string()))?;

    let mut samples = Vec::with_capacity(m + 1);
    let mut steps = Vec::with_capacity(m);
    let sample_at = |i: usize, x: State| {
        let t = time_at(i, 0);
        let (r_ref, v_ref, q_ref) = reference(traj, t);
        Sample { t, x, r_ref, v_ref, q_ref }
    };
    samples.push(sample_at(0, x_start));
    let mut diverged = false;
    let mut yref = [0.0; NY];
    yref[quadrotor::NX..].copy_from_slice(&hover);

    for i in 0..m {
        let x = plant.measurement();
        if i > 0 {
            solver.shift_with_prediction(dt).map_err(|e| SimError::Controller(e.to_string()))?;
        }
        let ocp = solver.ocp_mut();
        for k in 0..n {
            let (r, v, q) = reference(traj, time_at(i, k));
            yref[0..3].copy_from_slice(r.as_slice());
            yref[3..6].copy_from_slice(v.as_slice());
            yref[6..10].copy_from_slice(q.as_slice());
            ocp.set_yref(k, &yref).map_err(|e| SimError::Controller(e.to_string()))?;
        }
        let (r_e, _, q_e) = reference(traj, time_at(i, n));
        let yref_e = [r_e.x, r_e.y, r_e.z, q_e[0], q_e[1], q_e[2], q_e[3]];
        ocp.set_yref_e(&yref_e).map_err(|e| SimError::Controller(e.to_string()))?;

        // QP iterations of the speculative solve in prepare() count too.
        let mut prepare_qp_iterations = 0;
        let (outcome, solve_ms, prepare_ms, feedback_ms) = match config.mode {
            SolverMode::Rti => {
                let t0 = Instant::now();
                let prepared = solver.prepare();
                let prepare_ms = t0.elapsed().as_secs_f64() * 1e3;
                if let Ok(report) = &prepared {
                    prepare_qp_iterations = report.qp_iterations;
                }
                let t1 = Instant::now();
                let result = prepared.and_then(|_| solver.feedback(x.as_slice()));
                let feedback_ms = t1.elapsed().as_secs_f64() * 1e3;
                (result, prepare_ms + feedback_ms, prepare_ms, feedback_ms)
            }
            SolverMode::Sqp => {
                let t0 = Instant::now();
                let result = solver.ocp_mut().set_x0(x.as_slice()).map_err(Into::into).and_then(|()| solver.solve());
                (result, t0.elapsed().as_secs_f64() * 1e3, 0.0, 0.0)
            }
        };
        let feedback_factorizations = match (&outcome, config.mode) {
            (Ok(report), SolverMode::Rti) => report.qp_factorizations,
            _ => 0,
        };
        let (status, sqp_iterations, qp_iterations) = match &outcome {
            Ok(report) => (
                match report.status {
                    SqpStatus::Converged => StepStatus::Converged,
                    SqpStatus::MaxIterations => StepStatus::MaxIterations,
                    SqpStatus::RtiStep => StepStatus::RtiStep,
                },
                report.sqp_iterations,
                report.qp_iterations + prepare_qp_iterations,
            ),
            Err(_) => (StepStatus::Failed, 0, 0),
        };
        let mut u = *solver.u0();
        if !u.iter().all(|v| v.is_finite()) {
            u = Input::from(hover);
        }
        let mut saturated = [false; quadrotor::NU];
        for j in 0..quadrotor::NU {
            u[j] = u[j].clamp(lbu[j], ubu[j]);
            let tol = 1e-6 * (ubu[j] - lbu[j]);
            saturated[j] = u[j] - lbu[j] < tol || ubu[j] - u[j] < tol;
        }
        let f_ext = scenario.disturbance.force(plant.time());
        let rotor = config.inverse_mixer * Vector4::from(u);
        steps.push(StepRecord {
            u,
            rotor,
            solve_ms,
            prepare_ms,
            feedback_ms,
            sqp_iterations,
            qp_iterations,
            feedback_factorizations,
            status,
            saturated,
            f_ext,
        });

        plant.advance(&u, dt, &scenario.disturbance)?;
        let sample = sample_at(i + 1, plant.state());
        let err = sample.position_error().norm();
        samples.push(sample);
        on_step(i + 1, m);
        if !(err.is_finite() && err <= config.divergence_threshold) {
            diverged = true;
            break;
        }
    }
    Ok(RunLog {
        scenario: scenario.name.clone(),
        mode: config.mode,
        plant: plant.name().to_owned(),
        qp_engine: solver.engine_name().to_owned(),
        control_period: dt,
        lbu,
        ubu,
        f_max: config.f_max,
        loss_threshold: config.loss_threshold,
        wind_fraction: scenario.wind_fraction,
        samples,
        steps,
        diverged,
    })
}

impl RunLog {
    /// Whether the vehicle was ever upside down (`1 − 2 (qx² + qy²) < 0`).
    #[must_use]
    pub fn flipped(&self) -> bool {
        self.samples.iter().any(|s| tilt_cosine(&s.x) < 0.0)
    }
}
