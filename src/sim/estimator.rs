//! The disturbance estimator of the closed loop: [`kestrel::estimate::Ekf`]
//! on the quadrotor with the world force `f_ext` and the body torque
//! `tau_ext` as random-walk parameters, from the full measured state.
//!
//! **Motor lag.** When the motors' thrust follows the command through a
//! first-order lag (the physics plant's `motor_time_constant`), a filter that
//! predicts with the command sees the missing thrust of every manoeuvre as
//! a force and feeds it to the OCP, which then fights a force that is not
//! there; from a 20 ms lag on this was enough to lose the vehicle. The lag
//! is known to the controller side (the time constant is a setting,
//! `motor_time_constant` of a scenario file or the command line, and the
//! commands are the filter's own inputs), so [`quadrotor_ekf`] gives the
//! filter that lag: it predicts with the commanded input through it
//! ([`EkfSettings::input_time_constant`]), starting at hover. This was
//! chosen over modelling the lag in the OCP (four thrust states), which
//! would change the generated model, its kernels and every consumer of its
//! 13 states; the OCP still plans as if thrust followed the command, which
//! the feedback tolerates at these lags (the nominal controller flies them).

use crate::models::quadrotor::{self, Quadrotor, param, state};
use kestrel::estimate::{Ekf, EkfSettings, EstimateError, InnovationGate};
use kestrel::nalgebra::{Matrix4, SVector};

/// Whether and how the closed loop estimates the disturbance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The OCP keeps its nominal parameters (no disturbance).
    #[default]
    None,
    /// An extended Kalman filter estimates `f_ext` and `tau_ext`; every
    /// stage of the OCP gets the estimate before each solve.
    Ekf,
    /// No estimate: every stage of the OCP gets the plant's true external
    /// force at each step (no torque), as a perfect estimator would. A
    /// diagnostic, to tell what the estimate costs from what the controller
    /// does with it; a real vehicle has no such measurement.
    Truth,
}

impl EstimatorKind {
    /// `none`, `ekf` or `truth`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Ekf => "ekf",
            Self::Truth => "truth",
        }
    }

    /// Parses `none`, `ekf` or `truth`.
    ///
    /// # Errors
    /// A message listing the names.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "none" => Ok(Self::None),
            "ekf" => Ok(Self::Ekf),
            "truth" => Ok(Self::Truth),
            other => Err(format!("unknown estimator `{other}` (none, ekf or truth)")),
        }
    }
}

/// The quadrotor's EKF.
pub type QuadrotorEkf = Ekf<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>;

/// The estimated parameters, in the order of the filter's `d`:
/// `fext_x, fext_y, fext_z, tau_ext_x, tau_ext_y, tau_ext_z`.
pub const ESTIMATED: [usize; 6] =
    [param::FEXT_X, param::FEXT_Y, param::FEXT_Z, param::TAU_EXT_X, param::TAU_EXT_Y, param::TAU_EXT_Z];

/// The random walk of [`ESTIMATED`] in [`quadrotor_ekf_settings`]: the force
/// 0.5 N/√s, the torque 1e-4 N m/√s.
pub const PARAMETER_WALK: [f64; 6] = [0.5, 0.5, 0.5, 1e-4, 1e-4, 1e-4];

/// The closed loop's filter settings for the quadrotor (the Crazyflie,
/// m ≈ 0.027 kg, so m g ≈ 0.26 N).
///
/// Measurement: the whole state, with the physics plant's default sensor
/// noise in mind (mm in position, mrad in attitude). Process noise: small
/// on the state, since the RK4 step over one control period is accurate;
/// the model error is meant to land in `d`. Random walk of `f_ext`
/// 0.5 N/√s (about 2 m g/√s): fast enough to follow a wind onset within a
/// few control periods (the tuning was measured on the wind sweep, see the
/// README). The torque walks slower, 1e-4 N m/√s: on the physics plant a
/// faster one took the ground contact's torques at take-off for a
/// disturbance, measured: 0.067 m max error at 0.3 m g with 1e-3, 0.026 m
/// with 1e-4. Initially `f_ext` is 0 ± 0.3 N (about 1 m g) and `tau_ext`
/// 0 ± 1e-4 N m (1.5 % of the roll and pitch torque bounds).
#[must_use]
pub fn quadrotor_ekf_settings() -> EkfSettings {
    let mut s = EkfSettings::new::<{ quadrotor::NX }, { quadrotor::NP }>(ESTIMATED.to_vec());
    let (mut state_noise, mut measurement) = (vec![0.0; quadrotor::NX], vec![0.0; quadrotor::NX]);
    for i in 0..quadrotor::NX {
        let (process, sensor) = match i {
            state::PX..=state::PZ => (1e-3, 1e-3),
            state::VX..=state::VZ => (1e-2, 1e-2),
            state::QW..=state::QZ => (1e-3, 1e-3),
            _ => (1e-2, 1e-2),
        };
        state_noise[i] = process;
        measurement[i] = sensor;
    }
    s.initial_state_std.clone_from(&measurement);
    s.state_noise = state_noise;
    s.measurement_noise = measurement;
    s.parameter_noise = PARAMETER_WALK.to_vec();
    s.initial_parameter_std = vec![0.3, 0.3, 0.3, 1e-4, 1e-4, 1e-4];
    s
}

/// The torque random walk (N m/√s) of [`quadrotor_ekf`] when the motors
/// lag. With a 30 ms lag the attitude loop has little phase margin left, and
/// a torque estimate that follows the rotational dynamics (1e-4, the
/// default, or 1e-5) made it oscillate and flip on light, low-inertia draws
/// of `kestrel sweep line --plant physics --motor-time-constant 0.03`
/// (README); this one keeps the torque estimate to slow offsets, at the cost
/// of absorbing a torque disturbance (e.g. a weak rotor) slowly.
pub const LAGGED_TORQUE_WALK: f64 = 1e-6;

/// The force random walk (N/√s) of [`quadrotor_ekf`] in the air with an
/// innovation gate: 25 times quieter than the default 0.5, which the gate
/// makes up for at a sudden change. Measured on the 1.8 m g push after
/// take-off with sensor noise (16 noise seeds, with an earlier gate on every
/// row): 0.05 and 0.1 held fewer runs, 0.01 learnt too slowly after the
/// gate had closed.
pub const GATED_FORCE_WALK: f64 = 0.02;

/// The closed loop's filter: [`quadrotor_ekf_settings`] at the state `x0`
/// and parameters `p0`, with the motor lag `motor_time_constant` (s) between
/// command and thrust if there is one (then with the torque walk
/// [`LAGGED_TORQUE_WALK`]); the motors start at `hover` (at rest
/// on the ground their thrust is then taken to carry the weight, so that the
/// filter sees no disturbance in the resting vehicle).
///
/// With `gate` (a threshold of the normalised innovation squared of the
/// velocity rows, e.g. 20) the force walks at [`GATED_FORCE_WALK`] and an
/// [`InnovationGate`] lets it jump with its initial standard deviation
/// (0.3 N) whenever the measured velocity does not fit the prediction:
/// quiet under sensor noise, fast at a push's onset. The test leaves the
/// other rows out: on the lagged wind from the ground
/// (`scenarios/wind_0.3_lag.toml`, nominal OCP) the rotors' clipping shows
/// in the body rates, and a test on every row opened the gate hundreds of
/// times and, with a force walk of 0.05 N/√s or more, lost the vehicle.
/// While the vehicle touches the ground the caller suspends the gate (the
/// contact's forces, which the model lacks, open it at every step) and sets
/// the walk of [`parameter_walk`] with `contact`.
///
/// # Errors
/// As [`Ekf::new`] (e.g. a time constant or a gate that is not positive).
pub fn quadrotor_ekf(
    x0: &SVector<f64, { quadrotor::NX }>,
    p0: &SVector<f64, { quadrotor::NP }>,
    motor_time_constant: Option<f64>,
    gate: Option<f64>,
    hover: &SVector<f64, { quadrotor::NU }>,
) -> Result<QuadrotorEkf, EstimateError> {
    let mut settings = EkfSettings { input_time_constant: motor_time_constant, ..quadrotor_ekf_settings() };
    settings.parameter_noise = parameter_walk(motor_time_constant.is_some(), gate.is_some(), false).to_vec();
    if let Some(threshold) = gate {
        let mut jump = settings.initial_parameter_std.clone();
        jump[3..].fill(0.0);
        // A jump of the force shows in the velocity first; the rates carry
        // the rotors' clipping, which is no force.
        let rows = vec![state::VX, state::VY, state::VZ];
        settings.innovation_gate = Some(InnovationGate { threshold, parameter_std: jump, rows });
    }
    let mut ekf = QuadrotorEkf::new(&settings, x0, p0)?;
    ekf.set_acting_input(hover)?;
    Ok(ekf)
}

/// The random walk of [`ESTIMATED`] (N/√s, N m/√s): [`PARAMETER_WALK`],
/// with a motor lag (`lagged`: the torque at [`LAGGED_TORQUE_WALK`]), and
/// with an innovation gate (`gated`) the force at [`GATED_FORCE_WALK`]
/// unless the vehicle touches the ground (`contact`). On the ground the gate
/// is suspended and the force walks at the default pace, so that the filter
/// learns at lift-off what the contact's forces left in its estimate as
/// fast as without the gate: with the quiet walk there as well, the
/// take-off's transient on the physics plant grew from 0.0288 to 0.0346 m
/// (wind sweep with sensor noise, README) while the filter still learnt
/// the contact's forces. Now that [`held_in_contact`] holds them, the walk
/// on the ground makes no difference there (0.0154 m either way).
#[must_use]
pub fn parameter_walk(lagged: bool, gated: bool, contact: bool) -> [f64; 6] {
    let mut walk = PARAMETER_WALK;
    if lagged {
        walk[3..].fill(LAGGED_TORQUE_WALK);
    }
    if gated && !contact {
        walk[..3].fill(GATED_FORCE_WALK);
    }
    walk
}

/// The wrench `[fz, tx, ty, tz]` that rotors limited to `[0, f_max]` (N each)
/// deliver for the command `u`: the command's rotor thrusts
/// (`inverse_mixer`, [`crate::spec::Vehicle::inverse_mixer`]) clipped to the
/// limits and mixed back (`mixer`, its inverse). The filter predicts with this
/// instead of the command: when the plan asks for more than the rotors give
/// (full thrust and a torque at once, or a torque that needs a negative
/// thrust), a filter that predicts with the command sees the thrust the
/// rotors left out as a force, and at a steep tilt much of it horizontal.
/// Measured on `kestrel sweep line --plant physics --estimator ekf
/// --motor-time-constant 0.03 --estimator-motor-time-constant 0.03
/// --sensor-noise --runs 128 --mass-error 0.3 --inertia-error 0.3 --wind-max
/// 0.3 --initial-offset 0`: heavy draws that took off at full thrust read a
/// force (four times the true wind in the draw examined), tilted to 60
/// degrees and flipped; 91.4 % of the runs succeeded with seed 1 and 94.5 %
/// with seed 2, 99.2 % and 98.4 % with this input (and the horizontal force
/// released on the ground on speed alone; with [`driven`] 97.7 % and 98.4 %,
/// README).
#[must_use]
pub fn deliverable_input(
    u: &SVector<f64, { quadrotor::NU }>,
    mixer: &Matrix4<f64>,
    inverse_mixer: &Matrix4<f64>,
    f_max: f64,
) -> SVector<f64, { quadrotor::NU }> {
    // The input is the wrench `[fz, tx, ty, tz]`, so the mixers apply to it as it is.
    mixer * (inverse_mixer * u).map(|f| f.clamp(0.0, f_max))
}

/// How close to the ground (m) the vehicle's lowest point must be for
/// [`ground_contact`]: three standard deviations of the physics plant's
/// sensor noise in height (1 mm), so that a vehicle resting on the ground
/// reads as in contact.
pub const CONTACT_TOLERANCE: f64 = 3e-3;

/// Whether the vehicle in state `x` may touch the ground `z = 0`: the
/// lowest corner of its footprint, a square of half-width `half_width` (m)
/// around the body origin at the bottom of the frame, tilted with the
/// attitude, is within [`CONTACT_TOLERANCE`] of the ground.
#[must_use]
pub fn ground_contact(x: &SVector<f64, { quadrotor::NX }>, half_width: f64) -> bool {
    let (qw, qx, qy, qz) = (x[state::QW], x[state::QX], x[state::QY], x[state::QZ]);
    // The world z components of the body x and y axes (third row of R).
    let r31 = 2.0 * (qx * qz - qw * qy);
    let r32 = 2.0 * (qy * qz + qw * qx);
    x[state::PZ] - half_width * (r31.abs() + r32.abs()) <= CONTACT_TOLERANCE
}

/// Horizontal speed (m/s) above which a vehicle touching the ground may be
/// [`driven`]: eight standard deviations of the sweeps' velocity noise (1
/// cm/s per axis). Measured with the test of [`driven`] (`kestrel
/// wind-sweep --plant physics --ocp constrained --motor-time-constant 0.02
/// --estimator-motor-time-constant 0.02 --sensor-noise --fractions 0.3`,
/// max error from the ground; with `--wind-from 2`; `kestrel track
/// scenarios/wind_0.3_lag.toml --stage-steps 3x0.01,20x0.05`): 0.0485,
/// 0.0290 and 0.0254 m at 0.1 m/s; 0.0490, 0.0290 and 0.0257 m from 0.07 to
/// 0.09; at 0.05 and 0.06 the last is 0.0227 m, but without wind a vehicle
/// lifting off on one edge moves that fast ahead of the prediction, and the
/// run with the wind after take-off grows to 0.0330 m. On speed alone
/// (before that test) 0.05 to 0.08 m/s lost the heavy 30 ms draw of
/// `tests/motor_lag.rs`.
pub const SLIDING_SPEED: f64 = 0.08;

/// Whether the vehicle touching the ground in the measured state `x` is
/// pushed along it by a force the model lacks: it moves horizontally faster
/// than [`SLIDING_SPEED`], and faster along its motion than the filter
/// predicted (`predicted`, the filter's state before the update). Friction
/// only brakes a sliding vehicle, so a vehicle that outruns the prediction
/// is driven; one that lags it is braked by the ground, and learning from
/// it would take friction for a force against the motion (which, fed to the
/// plan, makes it push harder). Measured on `scenarios/wind_0.3_lag.toml`,
/// `--stage-steps 3x0.01,20x0.05`: max error 0.0298 m released on speed
/// alone (0.1 m/s), 0.0257 m with this test (0.08 m/s).
#[must_use]
pub fn driven(x: &SVector<f64, { quadrotor::NX }>, predicted: &SVector<f64, { quadrotor::NX }>) -> bool {
    let (vx, vy) = (x[state::VX], x[state::VY]);
    let (ahead_x, ahead_y) = (vx - predicted[state::VX], vy - predicted[state::VY]);
    vx.hypot(vy) > SLIDING_SPEED && ahead_x * vx + ahead_y * vy > 0.0
}

/// The estimated parameters ([`ESTIMATED`]) the filter holds while the
/// vehicle touches the ground (`contact`): the vertical force always, the
/// horizontal force unless the vehicle is [`driven`] along the ground
/// (`driven`), and the torques only when the filter models a motor lag
/// (`lagged`).
///
/// The contact's normal force and static friction are not in the model;
/// estimated, they wind up against the controller: the normal force reads
/// as lift, so the controller cuts thrust, which raises the normal force;
/// static friction cancels a horizontal push, which reads as a force
/// against it. A vehicle driven along the ground is different in the
/// horizontal: kinetic friction is at most μ times a normal force that
/// vanishes as the rotors take the weight, so its horizontal acceleration
/// is mostly the disturbance, and held there too the filter did not learn a
/// wind that dragged the vehicle along the ground before lift-off (`kestrel
/// wind-sweep --plant physics --ocp constrained --motor-time-constant 0.02
/// --estimator-motor-time-constant 0.02 --sensor-noise`: max error 0.090 m
/// at 0.3 m g held, 0.049 m released while driven). The vertical force stays
/// held while driven: released as well (with a lag), the normal force read
/// as lift (0.072 m).
///
/// The torques of a vehicle pivoting on one edge are the contact's too, but
/// learning them lets the controller tilt against the ground's resistance,
/// which a wind from the ground needs: held, `kestrel track wind --plant
/// physics --estimator ekf --wind-fraction 0.3` goes 0.057 m off, free
/// 0.026 m. Under a motor lag they are held all the same: free, the torque
/// of the dragged edge lost two heavy 30 ms draws of `tests/motor_lag.rs`,
/// a lagging thrust with the contact's estimate carried to lift-off flipped
/// light vehicles, and (measured again with the rule above) the lagged
/// wind sweep from the ground went 0.062 m off at 0.3 m g instead of
/// 0.049 m and crashed at 1.5 m g.
///
/// Without a lag, before the forces were held (`kestrel track line --plant
/// physics --estimator ekf`, no wind): RMSE 6.70 / 6.70 / 3.82 mm, against
/// 3.22 / 3.22 / 0.73 mm without the filter and 2.20 / 2.20 / 1.36 mm now;
/// the 0.3 m g wind from the ground 0.0255 m, now 0.0257 m. Holding the
/// torques as well gives the line 3.22 / 3.22 / 0.74 mm and the wind 0.057
/// m; holding only the vertical force, 2.64 / 2.64 / 1.63 mm and 0.031 m.
#[must_use]
pub fn held_in_contact(contact: bool, driven: bool, lagged: bool) -> [bool; 6] {
    let horizontal = contact && !driven;
    let torques = contact && lagged;
    [horizontal, horizontal, contact, torques, torques, torques]
}
