//! The disturbance estimator of the closed loop: [`kestrel::estimate::Ekf`]
//! on the quadrotor with the world force `f_ext` and the body torque
//! `tau_ext` as random-walk parameters, from the full measured state.

use crate::models::quadrotor::{self, Quadrotor, param, state};
use kestrel::estimate::{Ekf, EkfSettings};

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
}

impl EstimatorKind {
    /// `none` or `ekf`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Ekf => "ekf",
        }
    }

    /// Parses `none` or `ekf`.
    ///
    /// # Errors
    /// A message listing the names.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "none" => Ok(Self::None),
            "ekf" => Ok(Self::Ekf),
            other => Err(format!("unknown estimator `{other}` (none or ekf)")),
        }
    }
}

/// The quadrotor's EKF.
pub type QuadrotorEkf = Ekf<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>;

/// The estimated parameters, in the order of the filter's `d`:
/// `fext_x, fext_y, fext_z, tau_ext_x, tau_ext_y, tau_ext_z`.
pub const ESTIMATED: [usize; 6] =
    [param::FEXT_X, param::FEXT_Y, param::FEXT_Z, param::TAU_EXT_X, param::TAU_EXT_Y, param::TAU_EXT_Z];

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
    s.parameter_noise = vec![0.5, 0.5, 0.5, 1e-4, 1e-4, 1e-4];
    s.initial_parameter_std = vec![0.3, 0.3, 0.3, 1e-4, 1e-4, 1e-4];
    s
}
