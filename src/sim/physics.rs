//! The `physics` plant: an independent rigid-body simulation (rapier3d-f64)
//! with a ground half-space, driven through the rotors.
//!
//! The command `u = [fz, tx, ty, tz]` goes through the inverse mixer to four
//! rotor thrusts, each clipped to `[0, F_max]` (optionally through a
//! first-order motor lag), applied at the rotor positions of the "+" frame
//! along body z, plus the rotor-drag yaw torque `(km/kf) Σ ±F_i`. Gravity,
//! contacts and integration are rapier's (semi-implicit Euler at the plant
//! step). Gyroscopic forces are enabled explicitly, sleeping is disabled and
//! the forces are reset every step. Optional Gaussian sensor noise is added
//! to what the controller measures, not to the logged state.

use kestrel::nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use rapier3d_f64::math::{Pose, Vector};
use rapier3d_f64::prelude::*;

use crate::models::quadrotor::state;
use crate::sim::SimError;
use crate::sim::plant::{Input, Plant, State};
use crate::spec::Vehicle;

/// Options of the physics plant (all effects off by default).
#[derive(Debug, Clone, PartialEq)]
pub struct PhysicsSettings {
    /// First-order motor time constant (s); `None` = thrust follows the
    /// command at once.
    pub motor_time_constant: Option<f64>,
    /// Standard deviations of the measurement noise on
    /// `[position (m), velocity (m/s), attitude (rad, small-angle), rates (rad/s)]`;
    /// `None` = exact measurement.
    pub sensor_noise: Option<[f64; 4]>,
    /// Seed of the noise generator.
    pub noise_seed: u64,
    /// Coulomb friction of vehicle and ground.
    pub friction: f64,
    /// Half extents of the vehicle's box collider (m); its bottom face is at
    /// the body origin, so that the origin rests at `z = 0` on the ground.
    pub half_extents: [f64; 3],
    /// Per rotor: the thrust it gives over the thrust commanded (1 = as
    /// commanded; 0.8 = a rotor 20 % weaker than the controller thinks),
    /// applied before the clip to `[0, F_max]`.
    pub rotor_efficiency: [f64; 4],
}

impl Default for PhysicsSettings {
    fn default() -> Self {
        Self {
            motor_time_constant: None,
            sensor_noise: None,
            noise_seed: 1,
            friction: 0.8,
            half_extents: [0.045, 0.045, 0.005],
            rotor_efficiency: [1.0; 4],
        }
    }
}

/// Rotor positions in the body frame, "+" configuration: rotor 1 on +x,
/// counter-clockwise numbering.
fn rotor_positions(arm: f64) -> [Vector; 4] {
    [Vector::new(arm, 0.0, 0.0), Vector::new(0.0, arm, 0.0), Vector::new(-arm, 0.0, 0.0), Vector::new(0.0, -arm, 0.0)]
}

/// Yaw-torque sign of each rotor in the mixer `tz = (km/kf)(F1 - F2 + F3 - F4)`.
const YAW_SIGN: [f64; 4] = [1.0, -1.0, 1.0, -1.0];

/// The rapier world holding one quadrotor and the ground.
pub struct PhysicsPlant {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    body: RigidBodyHandle,
    gravity: f64,
    inverse_mixer: Matrix4<f64>,
    f_max: f64,
    /// Per rotor: the fraction of `f_max` it can give (1; less after a rotor fault).
    rotor_limit: [f64; 4],
    drag_ratio: f64,
    rotors_at: [Vector; 4],
    thrust: [f64; 4],
    settings: PhysicsSettings,
    rng: u64,
    plant_step: f64,
    steps: u64,
    t: f64,
}

impl core::fmt::Debug for PhysicsPlant {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PhysicsPlant").field("t", &self.t).field("thrust", &self.thrust).finish_non_exhaustive()
    }
}

fn to_vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x, v.y, v.z)
}

impl PhysicsPlant {
    /// The vehicle at rest, level, with its origin at `position` (on the
    /// ground when `position.z = 0`).
    ///
    /// # Errors
    /// [`SimError::Config`] for a bad step or settings.
    pub fn at_rest(
        vehicle: &Vehicle,
        plant_step: f64,
        position: &Vector3<f64>,
        settings: PhysicsSettings,
    ) -> Result<Self, SimError> {
        if !(plant_step.is_finite() && plant_step > 0.0) {
            return Err(SimError::Config(format!("plant_step must be positive, got {plant_step}")));
        }
        if let Some(tau) = settings.motor_time_constant {
            if !(tau.is_finite() && tau > 0.0) {
                return Err(SimError::Config(format!("motor_time_constant must be positive, got {tau}")));
            }
        }
        if !settings.rotor_efficiency.iter().all(|e| e.is_finite() && *e >= 0.0) {
            return Err(SimError::Config(format!(
                "rotor_efficiency must be finite and >= 0, got {:?}",
                settings.rotor_efficiency
            )));
        }
        if position.z < -1e-9 {
            return Err(SimError::Config(format!("start below the ground (z = {})", position.z)));
        }
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let inertia = Vector::new(vehicle.inertia[0], vehicle.inertia[1], vehicle.inertia[2]);
        let rb = RigidBodyBuilder::dynamic()
            .translation(to_vector(position))
            .can_sleep(false)
            .gyroscopic_forces_enabled(true)
            .additional_mass_properties(MassProperties::new(Vector::ZERO, vehicle.mass, inertia))
            .build();
        let body = bodies.insert(rb);
        let [hx, hy, hz] = settings.half_extents;
        // Massless collider (the mass properties above are the vehicle's), bottom at the body origin.
        let collider = ColliderBuilder::cuboid(hx, hy, hz)
            .translation(Vector::new(0.0, 0.0, hz))
            .density(0.0)
            .friction(settings.friction)
            .build();
        colliders.insert_with_parent(collider, body, &mut bodies);
        colliders.insert(ColliderBuilder::new(SharedShape::halfspace(Vector::Z)).friction(settings.friction).build());
        let params = IntegrationParameters { dt: plant_step, ..IntegrationParameters::default() };
        let hover = vehicle.hover_thrust() / 4.0;
        // A vehicle resting on the ground has its motors idle; one in the air starts at hover.
        let thrust = if position.z <= 1e-9 { [0.0; 4] } else { [hover; 4] };
        Ok(Self {
            bodies,
            colliders,
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            body,
            gravity: vehicle.gravity,
            inverse_mixer: vehicle.inverse_mixer(),
            f_max: vehicle.f_max(),
            rotor_limit: [1.0; 4],
            drag_ratio: vehicle.drag_ratio(),
            rotors_at: rotor_positions(vehicle.arm),
            thrust,
            rng: settings.noise_seed.max(1),
            settings,
            plant_step,
            steps: 0,
            t: 0.0,
        })
    }

    /// Current rotor thrusts after clipping and lag (N).
    #[must_use]
    pub fn rotor_thrusts(&self) -> [f64; 4] {
        self.thrust
    }

    /// The rotor thrusts the plant applies for command `u`: inverse mixer,
    /// clipped to `[0, F_max]` (before the lag; a limited rotor to its
    /// fraction of `F_max`, [`Plant::limit_rotor`]).
    #[must_use]
    pub fn commanded_thrusts(&self, u: &Input) -> [f64; 4] {
        let f = self.inverse_mixer * Vector4::new(u[0], u[1], u[2], u[3]);
        let efficiency = self.settings.rotor_efficiency;
        [0, 1, 2, 3].map(|i| (efficiency[i] * f[i]).clamp(0.0, self.f_max * self.rotor_limit[i]))
    }

    /// A standard normal sample (xorshift64* + Box-Muller; no dependency).
    fn gaussian(&mut self) -> f64 {
        let mut next = || {
            self.rng ^= self.rng >> 12;
            self.rng ^= self.rng << 25;
            self.rng ^= self.rng >> 27;
            ((self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u1, u2) = (next(), next());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

impl Plant for PhysicsPlant {
    fn name(&self) -> &'static str {
        "physics"
    }

    fn state(&self) -> State {
        let rb = &self.bodies[self.body];
        let p = rb.translation();
        let v = rb.linvel();
        let q = *rb.rotation();
        let w_world = rb.angvel();
        let w_body = q.inverse() * w_world;
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(state::PX).copy_from_slice(&[p.x, p.y, p.z]);
        x.fixed_rows_mut::<3>(state::VX).copy_from_slice(&[v.x, v.y, v.z]);
        // rapier / glam store (x, y, z, w); the model's order is (w, x, y, z), qw >= 0.
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        x.fixed_rows_mut::<4>(state::QW).copy_from_slice(&[s * q.w, s * q.x, s * q.y, s * q.z]);
        x.fixed_rows_mut::<3>(state::WX).copy_from_slice(&[w_body.x, w_body.y, w_body.z]);
        x
    }

    fn measurement(&mut self) -> State {
        let mut x = self.state();
        let Some(sigma) = self.settings.sensor_noise else { return x };
        for i in 0..3 {
            x[state::PX + i] += sigma[0] * self.gaussian();
            x[state::VX + i] += sigma[1] * self.gaussian();
            x[state::WX + i] += sigma[3] * self.gaussian();
        }
        // Attitude noise: a small random rotation applied in the body frame.
        let d = Vector3::new(self.gaussian(), self.gaussian(), self.gaussian()) * sigma[2];
        let q =
            UnitQuaternion::from_quaternion(Quaternion::new(x[state::QW], x[state::QX], x[state::QY], x[state::QZ]))
                * UnitQuaternion::from_scaled_axis(d);
        x.fixed_rows_mut::<4>(state::QW).copy_from_slice(&[q.w, q.i, q.j, q.k]);
        x
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn plant_step(&self) -> f64 {
        self.plant_step
    }

    fn limit_rotor(&mut self, rotor: usize, fraction: f64) -> Result<(), SimError> {
        if !(1..=4).contains(&rotor) || !(0.0..=1.0).contains(&fraction) {
            return Err(SimError::Config(format!(
                "rotor fault: rotor {rotor} (1..4) limited to {fraction} (0..1) of its thrust"
            )));
        }
        self.rotor_limit[rotor - 1] = fraction;
        Ok(())
    }

    fn step(&mut self, u: &Input, f_ext: &Vector3<f64>) -> Result<(), SimError> {
        let target = self.commanded_thrusts(u);
        match self.settings.motor_time_constant {
            None => self.thrust = target,
            Some(tau) => {
                // Exact discretisation of F' = (F_cmd - F) / tau over one step.
                let a = (-self.plant_step / tau).exp();
                for (f, t) in self.thrust.iter_mut().zip(target) {
                    *f = t + (*f - t) * a;
                }
            }
        }
        let rb = &mut self.bodies[self.body];
        rb.reset_forces(false);
        rb.reset_torques(false);
        let pose: Pose = *rb.position();
        let mut yaw = 0.0;
        for ((at, &f), sign) in self.rotors_at.iter().zip(&self.thrust).zip(YAW_SIGN) {
            rb.add_force_at_point(pose.rotation * Vector::new(0.0, 0.0, f), pose.transform_point(*at), true);
            yaw += sign * self.drag_ratio * f;
        }
        rb.add_torque(pose.rotation * Vector::new(0.0, 0.0, yaw), true);
        rb.add_force(to_vector(f_ext), true);
        self.pipeline.step(
            Vector::new(0.0, 0.0, -self.gravity),
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.steps += 1;
        self.t = self.steps as f64 * self.plant_step;
        let x = self.state();
        if x.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(SimError::Plant { t: self.t, reason: "rapier state is not finite".into() })
        }
    }
}
