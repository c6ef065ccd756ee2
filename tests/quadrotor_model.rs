//! The generated quadrotor dynamics are the `[model]` of
//! `data/benchmark/quadrotor.toml`: an independent Rust transcription of the
//! formulas agrees with the generated `ode`, and the vector field passes
//! physical checks (free fall, hover, climb, torques, gyroscopic coupling,
//! external force, quaternion-norm drift under RK4).

mod common;

use common::{QuadP, QuadU, QuadX, Vehicle, uniform};
use kestrel::Model;
use kestrel::nalgebra::{Matrix4, Vector3, Vector4};
use kestrel::verify::{Worst, worst_scaled_error};
use kestrel_app::models::quadrotor::{self, Quadrotor, input, param, state};

/// Agreement of the transcription with the generated code.
const TRANSCRIPTION_TOLERANCE: f64 = 1e-12;
/// Exactness of the physical checks (absolute; the values are of order g).
const PHYSICS_TOLERANCE: f64 = 1e-12;

fn kernels() -> quadrotor::Kernels {
    quadrotor::Kernels::new().expect("quadrotor kernels")
}

/// The toml's `[model]`, written from its comments, for any (not
/// necessarily unit) quaternion:
///
/// ```text
/// r' = v
/// v' = -g e3 + fz [2 (qx qz + qw qy), 2 (qy qz - qw qx), 1 - 2 (qx^2 + qy^2)] / m + f_ext / m
/// q' = 0.5 Omega(w) q,  Omega(w) = [[0,-wx,-wy,-wz],[wx,0,wz,-wy],[wy,-wz,0,wx],[wz,wy,-wx,0]]
/// w' = I^-1 (tau - w x (I w)),  I = diag(ixx, iyy, izz)
/// ```
fn reference_f(x: &QuadX, u: &QuadU, p: &QuadP) -> QuadX {
    let v = Vector3::new(x[state::VX], x[state::VY], x[state::VZ]);
    let q = Vector4::new(x[state::QW], x[state::QX], x[state::QY], x[state::QZ]);
    let (qw, qx, qy, qz) = (q[0], q[1], q[2], q[3]);
    let w = Vector3::new(x[state::WX], x[state::WY], x[state::WZ]);
    let (wx, wy, wz) = (w[0], w[1], w[2]);
    let (fz, tau) = (u[input::FZ], Vector3::new(u[input::TX], u[input::TY], u[input::TZ]));
    let m = p[param::MASS];
    let inertia = Vector3::new(p[param::IXX], p[param::IYY], p[param::IZZ]);
    let f_ext = Vector3::new(p[param::FEXT_X], p[param::FEXT_Y], p[param::FEXT_Z]);

    let body_z = Vector3::new(2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy));
    let v_dot = -p[param::GRAVITY] * Vector3::z() + body_z * fz / m + f_ext / m;
    #[rustfmt::skip]
    let omega = Matrix4::new(
        0.0, -wx, -wy, -wz,
        wx, 0.0, wz, -wy,
        wy, -wz, 0.0, wx,
        wz, wy, -wx, 0.0,
    );
    let q_dot = 0.5 * omega * q;
    let w_dot = (tau - w.cross(&inertia.component_mul(&w))).component_div(&inertia);

    let mut xdot = QuadX::zeros();
    xdot.fixed_rows_mut::<3>(state::PX).copy_from(&v);
    xdot.fixed_rows_mut::<3>(state::VX).copy_from(&v_dot);
    xdot.fixed_rows_mut::<4>(state::QW).copy_from(&q_dot);
    xdot.fixed_rows_mut::<3>(state::WX).copy_from(&w_dot);
    xdot
}

/// A level state at rest (identity attitude, zero velocity and rates).
fn level_at_rest() -> QuadX {
    let mut x = QuadX::zeros();
    x[state::PX] = 0.3;
    x[state::PY] = -1.2;
    x[state::PZ] = 2.0;
    x[state::QW] = 1.0;
    x
}

fn assert_close(what: &str, got: f64, want: f64) {
    assert!((got - want).abs() <= PHYSICS_TOLERANCE, "{what}: got {got:e}, expected {want:e}");
}

#[test]
fn generated_ode_equals_an_independent_transcription_of_the_spec() {
    let mut k = kernels();
    let mut rng = common::rng(0x0A_0001);
    let vehicle = Vehicle::get();
    let (mut unit, mut scaled) = (Worst::default(), Worst::default());
    for i in 0..1000 {
        let mut x = common::random_quadrotor_state(&mut rng);
        let u = common::random_quadrotor_input(&mut rng, vehicle);
        let p = common::random_quadrotor_parameters(&mut rng);
        unit.record(i, worst_scaled_error(&reference_f(&x, &u, &p), &k.ode(&x, &u, &p).expect("ode")));
        // The same point with |q| in [0.5, 1.5]: the form must hold off S^3.
        let s = uniform(&mut rng, 0.5, 1.5);
        for j in state::QW..=state::QZ {
            x[j] *= s;
        }
        scaled.record(i, worst_scaled_error(&reference_f(&x, &u, &p), &k.ode(&x, &u, &p).expect("ode")));
    }
    println!("transcription vs generated ode: unit q {unit}, |q| in [0.5, 1.5] {scaled}");
    assert!(unit.error <= TRANSCRIPTION_TOLERANCE, "unit quaternions: {unit}");
    assert!(scaled.error <= TRANSCRIPTION_TOLERANCE, "non-unit quaternions: {scaled}");
}

#[test]
fn spec_and_generated_defaults_agree() {
    let v = Vehicle::get();
    let p = Quadrotor::default_parameters();
    assert_eq!(p[param::MASS], v.mass);
    assert_eq!([p[param::IXX], p[param::IYY], p[param::IZZ]], v.inertia);
    assert_eq!(p[param::GRAVITY], v.gravity);
    assert_eq!([p[param::FEXT_X], p[param::FEXT_Y], p[param::FEXT_Z]], [0.0; 3]);
    // The bounds quoted in the spec: F_max = 2.25 m g / 4.
    let f_max = 2.25 * 0.027 * 9.81 / 4.0;
    assert!((v.f_max() - f_max).abs() < 1e-15);
    let (lo, hi) = v.input_bounds();
    let want_hi = [4.0 * f_max, 0.0397 * f_max, 0.0397 * f_max, 2.0 * (7.94e-12 / 3.16e-10) * f_max];
    for i in 0..4 {
        assert!((hi[i] - want_hi[i]).abs() <= 1e-15 * want_hi[i], "upper bound {i}: {} vs {}", hi[i], want_hi[i]);
        let want_lo = if i == input::FZ { 0.0 } else { -want_hi[i] };
        assert!((lo[i] - want_lo).abs() <= 1e-15 * want_hi[i], "lower bound {i}: {} vs {want_lo}", lo[i]);
    }
}

#[test]
fn samplers_stay_in_their_ranges() {
    let mut rng = common::rng(0x0A_0002);
    let vehicle = Vehicle::get();
    let (lo, hi) = vehicle.input_bounds();
    let mut mean_q = Vector4::zeros();
    let n = 20_000;
    for _ in 0..n {
        let x = common::random_quadrotor_state(&mut rng);
        let q = x.fixed_rows::<4>(state::QW);
        assert!((q.norm() - 1.0).abs() < 1e-14, "|q| = {}", q.norm());
        mean_q += q.abs();
        assert!(x.fixed_rows::<6>(state::PX).amax() <= 5.0);
        assert!(x.fixed_rows::<3>(state::WX).amax() <= 10.0);
        let u = common::random_quadrotor_input(&mut rng, vehicle);
        assert!((0..4).all(|i| lo[i] <= u[i] && u[i] <= hi[i]), "u = {u}");
        let p = common::random_quadrotor_parameters(&mut rng);
        let d = Quadrotor::default_parameters();
        for i in [param::MASS, param::IXX, param::IYY, param::IZZ] {
            assert!(p[i] >= 0.8 * d[i] && p[i] <= 1.2 * d[i]);
        }
        assert!(p.fixed_rows::<3>(param::FEXT_X).amax() <= 0.1);
    }
    // Uniform on S^3: the marginal density of every component is
    // (2/pi) sqrt(1 - t^2) on [-1, 1], so E|q_i| = 4 / (3 pi) = 0.4244.
    mean_q /= f64::from(n);
    let expected = 4.0 / (3.0 * core::f64::consts::PI);
    println!("mean |q_i| over {n} samples: {mean_q:?} (expected {expected:.4})");
    for i in 0..4 {
        assert!((mean_q[i] - expected).abs() < 0.01, "component {i}: {} vs {expected}", mean_q[i]);
    }
}

#[test]
fn free_fall_at_any_attitude() {
    let mut k = kernels();
    let mut rng = common::rng(0x0A_0003);
    let p = Quadrotor::default_parameters();
    let g = p[param::GRAVITY];
    for _ in 0..100 {
        let x = common::random_quadrotor_state(&mut rng);
        let xdot = k.ode(&x, &QuadU::zeros(), &p).expect("ode");
        for i in 0..3 {
            assert_eq!(xdot[state::PX + i], x[state::VX + i], "r' = v");
        }
        assert_close("vx'", xdot[state::VX], 0.0);
        assert_close("vy'", xdot[state::VY], 0.0);
        assert_close("vz'", xdot[state::VZ], -g);
    }
}

#[test]
fn hover_is_an_equilibrium() {
    let mut k = kernels();
    let p = Quadrotor::default_parameters();
    let hover = QuadU::from([p[param::MASS] * p[param::GRAVITY], 0.0, 0.0, 0.0]);
    let xdot = k.ode(&level_at_rest(), &hover, &p).expect("ode");
    println!("hover |x'|_inf = {:e}", xdot.amax());
    assert!(xdot.amax() <= PHYSICS_TOLERANCE, "hover x' = {xdot}");
    // With perturbed parameters too.
    let mut rng = common::rng(0x0A_0004);
    for _ in 0..100 {
        let mut p = common::random_quadrotor_parameters(&mut rng);
        p.fixed_rows_mut::<3>(param::FEXT_X).fill(0.0);
        let hover = QuadU::from([p[param::MASS] * p[param::GRAVITY], 0.0, 0.0, 0.0]);
        let xdot = k.ode(&level_at_rest(), &hover, &p).expect("ode");
        assert!(xdot.amax() <= PHYSICS_TOLERANCE, "hover x' = {xdot} with p = {p}");
    }
}

#[test]
fn twice_hover_thrust_climbs_at_one_g() {
    let mut k = kernels();
    let p = Quadrotor::default_parameters();
    let g = p[param::GRAVITY];
    let u = QuadU::from([2.0 * p[param::MASS] * g, 0.0, 0.0, 0.0]);
    let xdot = k.ode(&level_at_rest(), &u, &p).expect("ode");
    assert_close("vx'", xdot[state::VX], 0.0);
    assert_close("vy'", xdot[state::VY], 0.0);
    assert_close("vz'", xdot[state::VZ], g);
    assert!(xdot.fixed_rows::<7>(state::QW).amax() == 0.0, "attitude at rest must not move: {xdot}");
}

#[test]
fn a_body_torque_from_rest_accelerates_only_its_axis() {
    let mut k = kernels();
    let p = Quadrotor::default_parameters();
    let inertia = [p[param::IXX], p[param::IYY], p[param::IZZ]];
    let (_, hi) = Vehicle::get().input_bounds();
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let mut u = QuadU::from([p[param::MASS] * p[param::GRAVITY], 0.0, 0.0, 0.0]);
            let tau = sign * 0.5 * hi[input::TX + axis];
            u[input::TX + axis] = tau;
            let xdot = k.ode(&level_at_rest(), &u, &p).expect("ode");
            for j in 0..3 {
                let want = if j == axis { tau / inertia[axis] } else { 0.0 };
                let got = xdot[state::WX + j];
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "torque {tau} about axis {axis}: w'_{j} = {got}, expected {want}"
                );
            }
            assert!(xdot.fixed_rows::<10>(state::PX).amax() <= PHYSICS_TOLERANCE, "only w' moves: {xdot}");
        }
    }
}

#[test]
fn gyroscopic_coupling_has_the_sign_of_minus_w_cross_iw() {
    let mut k = kernels();
    // w = (2, 3, 0), I = diag(2, 3, 4) 1e-5:
    //   I w = (4, 9, 0) 1e-5,  w x I w = (0, 0, 2*9 - 3*4) 1e-5 = (0, 0, 6) 1e-5
    //   w'  = -I^-1 (w x I w) = (0, 0, -6/4) = (0, 0, -1.5)
    let mut p = Quadrotor::default_parameters();
    p[param::IXX] = 2e-5;
    p[param::IYY] = 3e-5;
    p[param::IZZ] = 4e-5;
    let mut x = level_at_rest();
    x[state::WX] = 2.0;
    x[state::WY] = 3.0;
    let xdot = k.ode(&x, &QuadU::zeros(), &p).expect("ode");
    println!("w = (2, 3, 0), I = (2, 3, 4)e-5: w' = {:?}", xdot.fixed_rows::<3>(state::WX).as_slice());
    assert_close("wx'", xdot[state::WX], 0.0);
    assert_close("wy'", xdot[state::WY], 0.0);
    assert!((xdot[state::WZ] + 1.5).abs() <= 1e-12, "wz' = {}, expected -1.5", xdot[state::WZ]);

    // The vehicle itself (ixx = iyy < izz), w = (2, 0, 3):
    //   w x I w = (0, wz ixx wx - wx izz wz, 0) = (0, 6 (ixx - izz), 0)
    //   wy' = 6 (izz - ixx) / iyy > 0
    let p = Quadrotor::default_parameters();
    let mut x = level_at_rest();
    x[state::WX] = 2.0;
    x[state::WZ] = 3.0;
    let xdot = k.ode(&x, &QuadU::zeros(), &p).expect("ode");
    let want = 6.0 * (p[param::IZZ] - p[param::IXX]) / p[param::IYY];
    println!("w = (2, 0, 3), nominal I: wy' = {} (expected {want})", xdot[state::WY]);
    assert!(want > 0.0);
    assert!((xdot[state::WY] - want).abs() <= 1e-12 * want, "wy' = {}, expected {want}", xdot[state::WY]);
    assert_close("wx'", xdot[state::WX], 0.0);
    assert_close("wz'", xdot[state::WZ], 0.0);
}

#[test]
fn external_force_adds_f_ext_over_m() {
    let mut k = kernels();
    let mut rng = common::rng(0x0A_0005);
    let vehicle = Vehicle::get();
    for _ in 0..100 {
        let x = common::random_quadrotor_state(&mut rng);
        let u = common::random_quadrotor_input(&mut rng, vehicle);
        let p = common::random_quadrotor_parameters(&mut rng);
        let mut p0 = p;
        p0.fixed_rows_mut::<3>(param::FEXT_X).fill(0.0);
        let delta = k.ode(&x, &u, &p).expect("ode") - k.ode(&x, &u, &p0).expect("ode");
        for i in 0..13 {
            let want = match i {
                state::VX..=state::VZ => p[param::FEXT_X + i - state::VX] / p[param::MASS],
                _ => 0.0,
            };
            assert!((delta[i] - want).abs() <= 1e-12, "entry {i}: x' changes by {}, expected {want}", delta[i]);
        }
    }
}

#[test]
fn rk4_roll_out_keeps_the_quaternion_unit() {
    let mut k = kernels();
    let p = Quadrotor::default_parameters();
    let hover = QuadU::from([p[param::MASS] * p[param::GRAVITY], 0.0, 0.0, 0.0]);
    let mut x = level_at_rest();
    x[state::WX] = 3.0;
    x[state::WY] = -2.0;
    x[state::WZ] = 1.0;
    let mut worst: f64 = 0.0;
    for _ in 0..20 {
        x = k.rk4(&x, &hover, &p, 0.05).expect("rk4");
        worst = worst.max((x.fixed_rows::<4>(state::QW).norm() - 1.0).abs());
    }
    println!(
        "1 s roll-out, w0 = (3, -2, 1): max ||q| - 1| = {worst:e}, final q = {:?}",
        x.fixed_rows::<4>(6).as_slice()
    );
    assert!(worst <= 1e-6, "quaternion norm drifted by {worst:e}");
    // It did rotate: the attitude moved well away from identity.
    assert!(x[state::QW] < 0.95, "q = {:?}", x.fixed_rows::<4>(state::QW).as_slice());
}
