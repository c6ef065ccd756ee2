//! An experiment: a lag-aware OCP against the motor lag of the physics
//! plant. The OCP plans with `quadrotor_lag` (`codegen/models/quadrotor_lag.py`),
//! the 13 states of the quadrotor plus the wrench the rotors give, which
//! follows the command through the plant's first-order lag; the closed loop
//! is that of `kestrel track` with the estimator (the filter of
//! `kestrel_app::sim::estimator`, told the lag), except that the OCP's
//! initial state also gets the acting wrench, run through the same lag from
//! the commands sent. The cost is the benchmark's on the 13 states, its
//! input weights on the acting wrench, and `--command-weight` times them on
//! the command. Prints the largest and the final position error; compare
//! with `kestrel track <scenario> --solver rti [--stage-steps ...]
//! [--estimator truth]`, the same loop planning without the lag.
//!
//!     cargo run --release --example lag_aware_ocp -- [--scenario FILE] [--mode rti|sqp]
//!         [--stage-steps 3x0.01,20x0.05] [--command-weight 0.1] [--truth]
//!         [--model-lag S]
//!
//! `--truth` hands the OCP the plant's true force instead of the filter's
//! estimate; `--model-lag` plans with that lag (s) instead of the
//! scenario's.
//!
//! Measured on `scenarios/wind_0.3_lag.toml` (20 ms lag, sensor noise),
//! RTI, it is not better where it counts: max error 0.034 m against 0.026 m
//! on `3x0.01,20x0.05`; on the uniform grids a little better (0.045-0.051 m
//! against 0.052 m on the benchmark grid, 0.031-0.034 m against 0.034 m on
//! `50x0.02`). `--model-lag 0.005` (close to instant thrust) on `100x0.01`
//! gives what `kestrel track` gives on that grid, and the error grows as the
//! model's lag approaches the true one; re-weighting the acting wrench did not
//! bring it back. Why is open; the README's motor-lag section has the
//! numbers.

use kestrel::Model;
use kestrel::control::{Controller, ControllerSettings, Mode, References};
use kestrel::nalgebra::{SVector, Vector3, Vector4};
use kestrel::qp::riccati::RiccatiSettings;
use kestrel_app::benchmark::{
    REFERENCE_CHANNELS, TERMINAL_STATES, align_attitude, disturbed_hover, normalise_attitude, reference_point,
    reference_signal, tilt_then,
};
use kestrel_app::models::quadrotor::{self, Quadrotor};
use kestrel_app::models::quadrotor_lag::{self, QuadrotorLag};
use kestrel_app::sim::estimator::{deliverable_input, driven, ground_contact, held_in_contact, quadrotor_ekf};
use kestrel_app::sim::scenario::resolve;
use kestrel_app::sim::{ClosedLoopConfig, PhysicsSettings, SolverMode, build_scenario_plant};
use kestrel_app::spec::parse_stage_steps;

struct Args {
    scenario: String,
    mode: SolverMode,
    steps: Option<Vec<f64>>,
    command_weight: f64,
    truth: bool,
    model_lag: Option<f64>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        scenario: "scenarios/wind_0.3_lag.toml".into(),
        mode: SolverMode::Rti,
        steps: None,
        command_weight: 0.1,
        truth: false,
        model_lag: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--scenario" => args.scenario = value()?,
            "--mode" => {
                args.mode = match value()?.as_str() {
                    "rti" => SolverMode::Rti,
                    "sqp" => SolverMode::Sqp,
                    other => return Err(format!("--mode rti|sqp, got {other}")),
                }
            }
            "--stage-steps" => args.steps = Some(parse_stage_steps(&value()?)?),
            "--command-weight" => {
                args.command_weight = value()?.parse().map_err(|e| format!("--command-weight: {e}"))?;
            }
            "--truth" => args.truth = true,
            "--model-lag" => {
                let lag: f64 = value()?.parse().map_err(|e| format!("--model-lag: {e}"))?;
                if !(lag.is_finite() && lag > 0.0) {
                    return Err(format!("--model-lag must be a positive time in s, got {lag}"));
                }
                args.model_lag = Some(lag);
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(args)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = parse_args()?;
    let (spec, scenarios, _) = resolve(None, &args.scenario, None)?;
    let sc = scenarios.first().ok_or("no scenario")?;
    let tau = sc.settings.motor_time_constant.ok_or("the scenario tells the controller no motor lag")?;
    let plant_tau = sc.physics.motor_time_constant;
    let mut config = ClosedLoopConfig::from_spec(&spec, args.mode);
    if let Some(steps) = &args.steps {
        config.use_grid(steps);
    }
    let base = &config.ocp;

    // The lag-aware OCP: the benchmark's weights on the 13 states, its input
    // weights on the acting wrench, a fraction of them on the command.
    let mut p = [0.0; quadrotor_lag::NP];
    p[..quadrotor::NP].copy_from_slice(&base.params);
    p[quadrotor_lag::param::MOTOR_TAU] = args.model_lag.unwrap_or(tau);
    let tracking = QuadrotorLag::COSTS.iter().find(|c| c.name == "tracking").ok_or("no tracking cost")?;
    let mut ocp = quadrotor_lag::Ocp::from_declaration(base.horizon, base.step, &p, &QuadrotorLag::declaration())?;
    if let Some(steps) = &base.steps {
        ocp = ocp.with_steps(steps)?;
    }
    let mut ocp = ocp.with_cost(tracking)?;
    let (w_x, w_u) = base.w_diag.split_at(quadrotor::NX);
    let w: Vec<f64> = w_x.iter().chain(w_u).copied().chain(w_u.iter().map(|w| w * args.command_weight)).collect();
    ocp.set_weight_diag(&w)?;
    ocp.set_terminal_weight_diag(&base.w_e_diag)?;
    // The nominal OCP's constraints: the rotor box on the inputs, no rotor rows.
    for rotor in ["rotor1", "rotor2", "rotor3", "rotor4"] {
        ocp.set_all_bounds(rotor, f64::NEG_INFINITY, f64::INFINITY)?;
    }
    ocp.set_all_input_bounds(&base.lbu, &base.ubu)?;
    let solver = quadrotor_lag::Solver::with_riccati_settings(ocp, config.sqp_settings(), RiccatiSettings::realtime())?;

    let dt = config.control_period;
    let traj = &sc.trajectory;
    let hover: SVector<f64, 4> = SVector::from(base.hover_input());
    let mode = match args.mode {
        SolverMode::Rti => Mode::Rti,
        SolverMode::Sqp => Mode::Sqp,
    };
    let mut plant = build_scenario_plant(sc, &spec.vehicle, &config)?;
    let x_start = plant.state();
    let half_width = {
        let [hx, hy, _] = PhysicsSettings::default().half_extents;
        hx.max(hy)
    };
    // The wrench the rotors give starts at hover, as the filter's: on the
    // ground the rotors are off, but the contact carries the weight, which
    // the model has no ground for.
    let mut acting = hover;
    let mut x_rest = SVector::<f64, { quadrotor_lag::NX }>::zeros();
    x_rest.fixed_rows_mut::<3>(0).copy_from(&x_start.fixed_rows::<3>(0));
    x_rest[quadrotor_lag::state::QW] = 1.0;
    x_rest.fixed_rows_mut::<4>(quadrotor::NX).copy_from(&hover);
    let offsets: Vec<f64> = (0..=solver.ocp().horizon()).map(|k| solver.ocp().node_time(k)).collect();
    let at = |i: usize, k: usize| ((i as f64 + offsets[k] / dt).round()) * dt;
    let mut controller = Controller::new(solver, ControllerSettings { mode, control_period: dt, safe_input: hover })?;
    controller.reset(&x_rest, &hover)?;
    let terminal = TERMINAL_STATES.map(|i| Quadrotor::STATE_NAMES[i]);
    let mut references =
        References::for_model::<QuadrotorLag, { quadrotor_lag::NX }, { quadrotor_lag::NU }, { quadrotor_lag::NP }>(
            &terminal,
            &REFERENCE_CHANNELS,
        )?;
    let mut ekf = quadrotor_ekf(&x_start, &base.params.into(), Some(tau), None, &hover)?;
    // The filter predicts with the wrench the rotors deliver, as the closed loop's.
    let (mixer, inverse_mixer, f_max) = (spec.vehicle.mixer(), spec.vehicle.inverse_mixer(), spec.vehicle.f_max());
    let (mass, gravity) = (base.params[quadrotor::param::MASS], base.params[quadrotor::param::GRAVITY]);
    let base_signal = reference_signal(traj);
    let decay = (-dt / p[quadrotor_lag::param::MOTOR_TAU]).exp();

    let m = config.control_steps(sc.duration)?;
    let (mut max_error, mut final_error, mut failed) = (0.0_f64, 0.0, 0usize);
    let mut last_attitude = None;
    let mut u_prev: Option<SVector<f64, 4>> = None;
    for i in 0..m {
        let mut x = plant.measurement();
        normalise_attitude(x.as_mut_slice()).map_err(|e| e.describe("the measured state"))?;
        align_attitude(x.as_mut_slice(), &mut last_attitude);
        // As in the closed loop, a rejected filter call leaves the filter as
        // it was and the OCP keeps the last estimate.
        if let Some(u) = &u_prev {
            let _ = ekf.predict(&deliverable_input(u, &mixer, &inverse_mixer, f_max), dt);
        }
        let contact = ground_contact(&x, half_width);
        let _ = ekf.hold_parameters(&held_in_contact(contact, driven(&x, ekf.state()), true));
        let _ = ekf.update(x.as_slice());
        let mut est = *ekf.parameters();
        if args.truth {
            // The plant's true force, no torque, as `--estimator truth`.
            est = base.params.into();
            let f = sc.disturbance.force(plant.time());
            use quadrotor::param::{FEXT_X, FEXT_Y, FEXT_Z};
            (est[FEXT_X], est[FEXT_Y], est[FEXT_Z]) = (f.x, f.y, f.z);
        }
        let mut params = p;
        params[..quadrotor::NP].copy_from_slice(est.as_slice());
        let force =
            Vector3::new(est[quadrotor::param::FEXT_X], est[quadrotor::param::FEXT_Y], est[quadrotor::param::FEXT_Z]);
        let (thrust, tilt) = match (!contact).then(|| disturbed_hover(mass, gravity, &force)).flatten() {
            Some((thrust, q)) => (thrust, q),
            None => (hover[0], Vector4::new(1.0, 0.0, 0.0, 0.0)),
        };
        references.set_constant("fz", thrust)?;
        references.set_constant("fz_a", thrust)?;
        let ocp = controller.begin_step()?;
        ocp.set_all_parameters(&params)?;
        references.fill(
            ocp,
            |k| at(i, k),
            |s, out: &mut [f64]| {
                base_signal(s, out);
                let q = tilt_then(&tilt, &Vector4::new(out[6], out[7], out[8], out[9]));
                out[6..10].copy_from_slice(q.as_slice());
            },
        )?;
        let mut x0 = [0.0; quadrotor_lag::NX];
        x0[..quadrotor::NX].copy_from_slice(x.as_slice());
        x0[quadrotor::NX..].copy_from_slice(acting.as_slice());
        controller.prepare();
        let control = controller.feedback(&x0);
        failed += usize::from(control.result.is_err());
        let u = control.u;
        plant.advance(&u, dt, &sc.disturbance)?;
        acting = u + (acting - u) * decay;
        u_prev = Some(u);
        let error = (plant.state().fixed_rows::<3>(0) - reference_point(traj, at(i + 1, 0)).0).norm();
        if !error.is_finite() || error > 20.0 {
            println!("diverged at step {i}");
            break;
        }
        max_error = max_error.max(error);
        final_error = error;
    }
    println!(
        "{{\"scenario\": \"{}\", \"mode\": \"{}\", \"estimator\": \"{}\", \"plant_lag_s\": {}, \"max_error_m\": {max_error:.4}, \"final_error_m\": {final_error:.4}, \"failed_steps\": {failed}}}",
        sc.name,
        args.mode,
        if args.truth { "truth" } else { "ekf" },
        plant_tau.map_or_else(|| "null".to_owned(), |t| t.to_string()),
    );
    Ok(())
}
