//! The extended Kalman filter of `kestrel::estimate` on the generated
//! models: it finds a constant disturbance force and torque on the
//! quadrotor (and a wrong pole mass of the cart-pole: the filter is not
//! quadrotor-only), rejects bad measurements with typed errors and stays
//! usable, and allocates nothing per step after construction.
//!
//! The "plant" here is the model's own RK4 at a ten times finer step (1 ms
//! against the filter's 10 ms), with seeded measurement noise, so that the
//! filter's prediction is not exactly the truth.

mod alloc_counter;
mod common;

use common::{CartP, CartU, CartX, QuadP, QuadU, QuadX};
use kestrel::estimate::{Ekf, EkfSettings, EstimateError, InnovationGate};
use kestrel::{Kernels, Model, ModelError};
use kestrel_app::models::cartpole::{self, Cartpole};
use kestrel_app::models::quadrotor::{self, Quadrotor, param, state};
use kestrel_app::sim::estimator::{ESTIMATED, QuadrotorEkf, quadrotor_ekf_settings};
use rand::Rng;

const DT: f64 = 0.01;
const SUBSTEPS: usize = 10;

/// The true disturbance: 0.3 m g along x (as the wind scenario), a little
/// along y and z, and a torque of about 2 % of the roll/pitch bound.
fn true_parameters() -> QuadP {
    let mut p = Quadrotor::default_parameters();
    let mg = p[param::MASS] * p[param::GRAVITY];
    p[param::FEXT_X] = 0.3 * mg;
    p[param::FEXT_Y] = -0.05 * mg;
    p[param::FEXT_Z] = 0.02 * mg;
    p[param::TAU_EXT_X] = 1e-4;
    p[param::TAU_EXT_Y] = -5e-5;
    p[param::TAU_EXT_Z] = 2e-5;
    p
}

/// A quadrotor plant hovering under a hand-made stabilising law (so that
/// the flight stays bounded without the NMPC): thrust and a PD on the
/// attitude and rates that does not know the disturbance.
struct QuadPlant {
    kernels: Kernels<Quadrotor, { quadrotor::NX }, { quadrotor::NU }, { quadrotor::NP }>,
    x: QuadX,
    p: QuadP,
}

impl QuadPlant {
    fn new(p: QuadP) -> Self {
        let mut x = QuadX::zeros();
        x[state::PZ] = 1.0;
        x[state::QW] = 1.0;
        Self { kernels: Kernels::new().unwrap(), x, p }
    }

    fn control(&self, t: f64) -> QuadU {
        let p = Quadrotor::default_parameters();
        // Small-angle PD to level (natural frequency 20 rad/s, damping 1 on
        // the angle 2 q), plus a little excitation.
        let pd = |inertia: f64, q: f64, w: f64| -inertia * (400.0 * 2.0 * q + 40.0 * w);
        let x = &self.x;
        let wobble = 2e-5 * (3.0 * t).sin();
        QuadU::new(
            p[param::MASS] * p[param::GRAVITY] * (1.0 + 0.05 * (2.0 * t).sin()),
            pd(p[param::IXX], x[state::QX], x[state::WX]) + wobble,
            pd(p[param::IYY], x[state::QY], x[state::WY]) - wobble,
            pd(p[param::IZZ], x[state::QZ], x[state::WZ]),
        )
    }

    fn advance(&mut self, u: &QuadU) {
        for _ in 0..SUBSTEPS {
            self.x = self.kernels.rk4(&self.x, u, &self.p, DT / SUBSTEPS as f64).unwrap();
        }
    }
}

fn noisy<const N: usize>(
    x: &kestrel::nalgebra::SVector<f64, N>,
    sigma: &[f64],
    rng: &mut impl Rng,
) -> kestrel::nalgebra::SVector<f64, N> {
    // Uniform noise of standard deviation sigma (half-width sigma √3).
    kestrel::nalgebra::SVector::from_fn(|i, _| x[i] + sigma[i] * 3f64.sqrt() * common::uniform(rng, -1.0, 1.0))
}

#[test]
fn the_quadrotor_filter_finds_a_constant_force_and_torque() {
    let truth = true_parameters();
    let mut plant = QuadPlant::new(truth);
    let settings = quadrotor_ekf_settings();
    let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    let mut rng = common::rng(0xE4F_0001);
    // Sensor noise of a tenth of what the filter assumes.
    let sigma: Vec<f64> = settings.measurement_noise.iter().map(|s| 0.1 * s).collect();
    let (mut worst_late, mut mean_late) = ([0.0f64; 6], [0.0f64; 6]);
    for i in 0..300 {
        let t = i as f64 * DT;
        let u = plant.control(t);
        plant.advance(&u);
        let y = noisy(&plant.x, &sigma, &mut rng);
        ekf.step(&u, DT, y.as_slice()).unwrap();
        // After one second, the estimate must have settled.
        if i >= 100 {
            for (c, &j) in ESTIMATED.iter().enumerate() {
                let e = ekf.parameters()[j] - truth[j];
                worst_late[c] = worst_late[c].max(e.abs());
                mean_late[c] += e / 200.0;
            }
        }
    }
    let mg = truth[param::MASS] * truth[param::GRAVITY];
    println!("after 1 s, worst error {worst_late:?}, mean error {mean_late:?} (force N, torque N m; m g = {mg} N)");
    // The mean (what an offset comes from) within 0.2 % of m g and 1 % of the
    // largest torque component; the noisy worst within 3 % and 10 %.
    for c in 0..3 {
        assert!(mean_late[c].abs() < 2e-3 * mg && worst_late[c] < 0.03 * mg, "force {c}: {worst_late:?} {mean_late:?}");
        assert!(mean_late[3 + c].abs() < 1e-6 && worst_late[3 + c] < 1e-5, "torque {c}: {worst_late:?} {mean_late:?}");
    }
    // The filter's own uncertainty shrank from its initial value and covers
    // the errors it made (its noise model is ten times the actual noise);
    // the other parameters were left alone.
    for c in 0..6 {
        let std = ekf.parameter_std(c).unwrap();
        assert!(std < settings.initial_parameter_std[c] && worst_late[c] < 3.0 * std, "{c}: std {std}, {worst_late:?}");
    }
    assert_eq!(ekf.parameter_std(6), None, "six estimated parameters");
    for j in [param::MASS, param::IXX, param::IYY, param::IZZ, param::GRAVITY] {
        assert_eq!(ekf.parameters()[j], Quadrotor::DEFAULT_PARAMETERS[j]);
    }
}

#[test]
fn bad_measurements_are_typed_errors_and_the_filter_stays_usable() {
    let mut plant = QuadPlant::new(true_parameters());
    let settings = quadrotor_ekf_settings();
    let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    for i in 0..20 {
        let u = plant.control(i as f64 * DT);
        plant.advance(&u);
        ekf.step(&u, DT, plant.x.as_slice()).unwrap();
    }
    let (x, p, cov) = (*ekf.state(), *ekf.parameters(), ekf.covariance().clone());
    let u = plant.control(0.2);
    plant.advance(&u);
    let mut y = plant.x;
    y[state::VY] = f64::NAN;
    let err = ekf.step(&u, DT, y.as_slice()).unwrap_err();
    assert!(
        matches!(err, EstimateError::Measurement(ModelError::NonFinite { index, .. }) if index == state::VY),
        "{err:?}"
    );
    assert!(matches!(ekf.update(y.as_slice()), Err(EstimateError::Measurement(_))));
    let short = &plant.x.as_slice()[..12];
    assert!(matches!(
        ekf.step(&u, DT, short),
        Err(EstimateError::Measurement(ModelError::Dimension { expected: 13, got: 12, .. }))
    ));
    let mut bad_u = u;
    bad_u[0] = f64::INFINITY;
    assert!(matches!(
        ekf.step(&bad_u, DT, plant.x.as_slice()),
        Err(EstimateError::Model(ModelError::NonFinite { .. }))
    ));
    assert!(matches!(ekf.predict(&u, -DT), Err(EstimateError::Model(ModelError::Step(_)))));
    // Nothing moved.
    assert_eq!((*ekf.state(), *ekf.parameters()), (x, p));
    assert_eq!(ekf.covariance(), &cov);
    // The next good measurement is taken (it predicts over the held input
    // and updates as usual).
    ekf.step(&u, DT, plant.x.as_slice()).unwrap();
    assert!((ekf.state() - plant.x).norm() < 1e-2, "{}", (ekf.state() - plant.x).norm());
    assert_ne!(*ekf.parameters(), p, "the update moved the estimate");
}

#[test]
fn the_parameter_walk_can_change_between_steps() {
    let mut plant = QuadPlant::new(true_parameters());
    let settings = quadrotor_ekf_settings();
    let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    let u = plant.control(0.0);
    plant.advance(&u);
    for (bad, needle) in [(&[0.1; 5][..], "5 entries for 6"), (&[0.1, 0.1, -0.1, 0.0, 0.0, 0.0], "-0.1")] {
        let err = ekf.set_parameter_noise(bad).unwrap_err();
        assert!(matches!(&err, EstimateError::Settings(m) if m.contains(needle)), "{err}");
    }
    // The force's variance grows by the walk over a prediction: a walk ten
    // times faster grows it a hundred times as much.
    let p0 = ekf.covariance()[(quadrotor::NX, quadrotor::NX)];
    let mut slow = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    slow.set_parameter_noise(&[0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4]).unwrap();
    ekf.predict(&u, DT).unwrap();
    slow.predict(&u, DT).unwrap();
    let fast_growth = ekf.covariance()[(quadrotor::NX, quadrotor::NX)] - p0;
    let slow_growth = slow.covariance()[(quadrotor::NX, quadrotor::NX)] - p0;
    assert!((fast_growth / slow_growth - 100.0).abs() < 1e-6, "{fast_growth} against {slow_growth}");
}

#[test]
fn inconsistent_settings_are_rejected() {
    let x = QuadX::from_fn(|i, _| if i == state::QW { 1.0 } else { 0.0 });
    let p = Quadrotor::default_parameters();
    type Edit = fn(&mut EkfSettings);
    fn gate(threshold: f64, std: f64, n: usize) -> Option<InnovationGate> {
        Some(InnovationGate { threshold, parameter_std: vec![std; n], rows: vec![] })
    }
    fn gate_rows(rows: Vec<usize>) -> Option<InnovationGate> {
        Some(InnovationGate { threshold: 80.0, parameter_std: vec![0.1; 6], rows })
    }
    let cases: [(&str, Edit); 10] = [
        ("out of range", |s| s.estimated.push(quadrotor::NP)),
        ("listed twice", |s| s.measured.push(0)),
        ("measurement_noise has", |s| {
            s.measurement_noise.pop();
        }),
        ("finite and positive", |s| s.measurement_noise[0] = 0.0),
        ("not negative", |s| s.parameter_noise[0] = -1.0),
        ("threshold is NaN", |s| s.innovation_gate = gate(f64::NAN, 0.1, 6)),
        ("parameter_std has 5 entries, expected 6", |s| s.innovation_gate = gate(80.0, 0.1, 5)),
        ("parameter_std has the entry -0.1", |s| s.innovation_gate = gate(80.0, -0.1, 6)),
        ("rows has the row 13; the measurement has 13", |s| s.innovation_gate = gate_rows(vec![3, 13])),
        ("rows lists the row 4 twice", |s| s.innovation_gate = gate_rows(vec![4, 4])),
    ];
    for (needle, edit) in cases {
        let mut settings = quadrotor_ekf_settings();
        edit(&mut settings);
        let err = QuadrotorEkf::new(&settings, &x, &p).unwrap_err();
        assert!(matches!(&err, EstimateError::Settings(m) if m.contains(needle)), "{needle}: {err}");
    }
}

/// A force walk of `walk` N/√s with or without the innovation gate, under sensor
/// noise at the filter's assumed level, against a force that jumps from 0
/// to 1.5 m g along x at 5 s.
fn fly_a_force_step(walk: f64, gate: Option<InnovationGate>) -> (QuadrotorEkf, f64, f64, usize) {
    let mut truth = Quadrotor::default_parameters();
    let mut plant = QuadPlant::new(truth);
    let mut settings = quadrotor_ekf_settings();
    settings.parameter_noise[..3].fill(walk);
    settings.innovation_gate = gate;
    let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &truth).unwrap();
    let mut rng = common::rng(0xE4F_0002);
    let mg = truth[param::MASS] * truth[param::GRAVITY];
    let (mut quiet_worst, mut openings_before) = (0.0f64, 0);
    for i in 0..503 {
        let t = i as f64 * DT;
        if i == 500 {
            truth[param::FEXT_X] = 1.5 * mg;
            plant.p = truth;
            openings_before = ekf.gate_openings();
        }
        let u = plant.control(t);
        plant.advance(&u);
        ekf.step(&u, DT, noisy(&plant.x, &settings.measurement_noise, &mut rng).as_slice()).unwrap();
        if (300..500).contains(&i) {
            quiet_worst = quiet_worst.max(ekf.parameters()[param::FEXT_X].abs());
        }
    }
    // What is left of the step three updates after it.
    let left = (ekf.parameters()[param::FEXT_X] - truth[param::FEXT_X]).abs() / (1.5 * mg);
    (ekf, quiet_worst / mg, left, openings_before)
}

#[test]
fn the_innovation_gate_learns_a_sudden_force_that_a_quiet_walk_does_not() {
    let gate = InnovationGate { threshold: 80.0, parameter_std: vec![0.3, 0.3, 0.3, 0.0, 0.0, 0.0], rows: vec![] };
    let (_, loud_noise, loud_left, _) = fly_a_force_step(quadrotor_ekf_settings().parameter_noise[0], None);
    let (quiet, quiet_noise, quiet_left, _) = fly_a_force_step(0.02, None);
    let (gated, gated_noise, gated_left, openings_before) = fly_a_force_step(0.02, Some(gate));
    println!(
        "default walk: |f̂| before the step {loud_noise:.4} m g, {:.0} % of the step left after 3 updates; \
         quiet walk: |f̂| before the step {quiet_noise:.4} m g, {:.0} % of the step left after 3 updates; \
         gated: {gated_noise:.4} m g, {:.0} % left, gate opened {openings_before} times before and {} after",
        100.0 * loud_left,
        100.0 * quiet_left,
        100.0 * gated_left,
        gated.gate_openings() - openings_before
    );
    assert_eq!(quiet.gate_openings(), 0, "no gate, no openings");
    // Before the step the gate stays shut (noise alone does not open it), so
    // the gated filter is as quiet as the plain one.
    assert_eq!(openings_before, 0);
    assert_eq!(gated_noise, quiet_noise);
    assert!(quiet_left > 0.5, "the quiet walk learns the step slowly: {quiet_left}");
    // The default walk is fast and loud.
    assert!(loud_noise > 2.0 * quiet_noise, "{loud_noise} against {quiet_noise}");
    assert!(gated_left < 0.1 && gated.gate_openings() > 0, "the gate learns it: {gated_left}");
}

#[test]
fn a_gate_on_the_velocity_rows_ignores_a_torque_step() {
    // A torque the filter's walk cannot follow at once shows in the rates:
    // a gate on every row opens on it (and jumps the force, which is wrong),
    // one on the velocity rows does not; both open on a force step.
    let gate =
        |rows: Vec<usize>| InnovationGate { threshold: 30.0, parameter_std: vec![0.3, 0.3, 0.3, 0.0, 0.0, 0.0], rows };
    let fly = |rows: Vec<usize>, step: fn(&mut QuadP)| {
        let mut truth = Quadrotor::default_parameters();
        let mut plant = QuadPlant::new(truth);
        let mut settings = quadrotor_ekf_settings();
        settings.parameter_noise[..3].fill(0.02);
        settings.innovation_gate = Some(gate(rows));
        let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &truth).unwrap();
        for i in 0..510 {
            if i == 500 {
                step(&mut truth);
                plant.p = truth;
            }
            let u = plant.control(i as f64 * DT);
            plant.advance(&u);
            ekf.step(&u, DT, plant.x.as_slice()).unwrap();
        }
        ekf.gate_openings()
    };
    let torque: fn(&mut QuadP) = |p| p[param::TAU_EXT_X] = 2e-4;
    let force: fn(&mut QuadP) = |p| p[param::FEXT_X] = 0.3;
    let velocity = vec![state::VX, state::VY, state::VZ];
    let (all_torque, velocity_torque) = (fly(vec![], torque), fly(velocity.clone(), torque));
    let (all_force, velocity_force) = (fly(vec![], force), fly(velocity, force));
    println!(
        "gate openings on a torque step: {all_torque} (all rows), {velocity_torque} (velocity); on a force step: {all_force}, {velocity_force}"
    );
    assert!(all_torque > 0 && velocity_torque == 0);
    assert!(all_force > 0 && velocity_force > 0);
}

#[test]
fn the_normalised_innovation_squared_is_that_of_the_prior() {
    let mut plant = QuadPlant::new(true_parameters());
    let settings = quadrotor_ekf_settings();
    let mut ekf = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    let mut rng = common::rng(0xE4F_0003);
    let r = kestrel::nalgebra::DMatrix::from_diagonal(&kestrel::nalgebra::DVector::from_iterator(
        quadrotor::NX,
        settings.measurement_noise.iter().map(|s| s * s),
    ));
    let mut mean = 0.0;
    for i in 0..200 {
        let u = plant.control(i as f64 * DT);
        plant.advance(&u);
        let y = noisy(&plant.x, &settings.measurement_noise, &mut rng);
        ekf.predict(&u, DT).unwrap();
        // ε = νᵀ S⁻¹ ν with S = P_xx + R, by nalgebra's Cholesky.
        let nu = y - ekf.state();
        let s = ekf.covariance().view((0, 0), (quadrotor::NX, quadrotor::NX)) + &r;
        let direct = nu.dot(
            &s.cholesky()
                .unwrap()
                .solve(&kestrel::nalgebra::DVector::from_column_slice(nu.as_slice()))
                .fixed_rows::<{ quadrotor::NX }>(0),
        );
        ekf.update(y.as_slice()).unwrap();
        let nis = ekf.normalised_innovation_squared();
        assert!((nis - direct).abs() <= 1e-9 * direct, "{i}: {nis} against {direct}");
        mean += nis / 200.0;
    }
    // Chi-square with 13 degrees of freedom would have mean 13; the filter's
    // process noise is larger than this plant's (which has none), so less.
    println!("mean ε over 200 updates: {mean:.2} (13 measured rows)");
    assert!(mean > 1.0 && mean < 2.0 * quadrotor::NX as f64, "{mean}");
}

#[test]
fn a_filter_step_allocates_nothing() {
    let mut plant = QuadPlant::new(true_parameters());
    let mut ekf = QuadrotorEkf::new(&quadrotor_ekf_settings(), &plant.x, &Quadrotor::default_parameters()).unwrap();
    // A gate that opens at every update, so that its second factorisation runs.
    let always = InnovationGate { threshold: 1e-12, parameter_std: vec![0.1; ESTIMATED.len()], rows: vec![] };
    let settings = EkfSettings { innovation_gate: Some(always), ..quadrotor_ekf_settings() };
    let mut gated = QuadrotorEkf::new(&settings, &plant.x, &Quadrotor::default_parameters()).unwrap();
    let mut nan = plant.x;
    nan[0] = f64::NAN;
    let ((), during) = alloc_counter::counting(|| {
        for i in 0..200 {
            let u = plant.control(i as f64 * DT);
            plant.advance(&u);
            ekf.step(&u, DT, plant.x.as_slice()).unwrap();
            gated.step(&u, DT, plant.x.as_slice()).unwrap();
            // A rejected measurement allocates nothing either.
            assert!(ekf.step(&u, DT, nan.as_slice()).is_err());
        }
    });
    assert_eq!(during, 0, "allocations in 200 filter steps");
    assert!(gated.gate_openings() > 0);
}

#[test]
fn the_cartpole_filter_finds_a_wrong_pole_mass() {
    use cartpole::param as cp;
    let nominal = Cartpole::default_parameters();
    let mut truth: CartP = nominal;
    truth[cp::MASS_POLE] *= 1.3;
    let mut settings = EkfSettings::new::<{ cartpole::NX }, { cartpole::NP }>(vec![cp::MASS_POLE]);
    settings.state_noise = vec![1e-4; cartpole::NX];
    settings.measurement_noise = vec![1e-3; cartpole::NX];
    settings.initial_state_std = vec![1e-3; cartpole::NX];
    settings.parameter_noise = vec![1e-2];
    settings.initial_parameter_std = vec![0.5 * nominal[cp::MASS_POLE]];
    let mut kernels = Kernels::<Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>::new().unwrap();
    let mut x = CartX::zeros();
    x[cartpole::state::THETA] = 0.5;
    let mut ekf =
        Ekf::<Cartpole, { cartpole::NX }, { cartpole::NU }, { cartpole::NP }>::new(&settings, &x, &nominal).unwrap();
    let h = 0.02;
    for i in 0..500 {
        let u = CartU::new(2.0 * (1.7 * i as f64 * h).sin());
        for _ in 0..SUBSTEPS {
            x = kernels.rk4(&x, &u, &truth, h / SUBSTEPS as f64).unwrap();
        }
        ekf.step(&u, h, x.as_slice()).unwrap();
    }
    let found = ekf.parameters()[cp::MASS_POLE];
    let relative = (found - truth[cp::MASS_POLE]).abs() / truth[cp::MASS_POLE];
    println!(
        "pole mass: nominal {}, true {}, found {found} ({relative:.1e})",
        nominal[cp::MASS_POLE],
        truth[cp::MASS_POLE]
    );
    assert!(relative < 0.01, "{found} vs {}", truth[cp::MASS_POLE]);
}

/// The closed loop of the benchmark (RTI, RK4 plant) on the line with a
/// constant wind along x: with the estimator the offset vanishes and the
/// transient stays small, where the nominal NMPC keeps an offset.
#[test]
fn with_the_estimator_the_wind_offset_vanishes_in_closed_loop() {
    use kestrel_app::report::Summary;
    use kestrel_app::sim::{ClosedLoopConfig, EstimatorKind, Scenario, SolverMode, fly_rk4};
    use kestrel_app::spec::BenchmarkSpec;
    let spec = BenchmarkSpec::builtin();
    let fly = |name: &str, fraction: Option<f64>, estimator: EstimatorKind| {
        let config = ClosedLoopConfig { estimator, ..ClosedLoopConfig::from_spec(&spec, SolverMode::Rti) };
        let scenario = Scenario::builtin(&spec, name, fraction).unwrap().remove(0);
        let log = fly_rk4(&config, &scenario, |_, _| {}).unwrap();
        assert_eq!(log.estimator_rejections, 0);
        assert_eq!(log.steps.iter().all(|s| s.estimate.is_some()), estimator == EstimatorKind::Ekf);
        Summary::of(&log)
    };
    let nominal = fly("wind", Some(0.3), EstimatorKind::None);
    let ekf = fly("wind", Some(0.3), EstimatorKind::Ekf);
    println!(
        "wind 0.3 m g: max / final error {:.4} / {:.4} m nominal, {:.4} / {:.4} m with the EKF",
        nominal.max_error_m, nominal.final_error_m, ekf.max_error_m, ekf.final_error_m
    );
    assert!(nominal.final_error_m > 0.1, "the nominal offset: {}", nominal.final_error_m);
    assert!(ekf.final_error_m <= 5e-3 && ekf.max_error_m <= 0.03, "{} {}", ekf.final_error_m, ekf.max_error_m);
    // Beyond where the nominal NMPC is lost (1.7 m g), still not lost.
    let strong = fly("wind", Some(1.9), EstimatorKind::Ekf);
    println!("wind 1.9 m g with the EKF: max / final error {:.4} / {:.4} m", strong.max_error_m, strong.final_error_m);
    assert!(strong.max_error_m < 0.5 && strong.final_error_m <= 5e-3, "{strong:?}");
    // Without a disturbance the estimator costs nothing: RMSE within 5 %.
    for name in ["line", "circle"] {
        let (off, on) = (fly(name, None, EstimatorKind::None), fly(name, None, EstimatorKind::Ekf));
        println!("{name}: RMSE {:.6} m without, {:.6} m with the EKF", off.rmse_norm_m, on.rmse_norm_m);
        assert!(on.rmse_norm_m <= 1.05 * off.rmse_norm_m, "{name}: {} vs {}", on.rmse_norm_m, off.rmse_norm_m);
    }
}
