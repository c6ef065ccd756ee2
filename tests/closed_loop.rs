//! Closed-loop checks on the `rk4` plant, with the default (Riccati) QP
//! engine:
//!
//! - RTI on line, circle and lemniscate, SQP on the line: per-axis RMSE
//!   within 5 % (or 0.05 mm) of the acados anchor
//!   (`data/benchmark/acados_anchor_rmse.json`, copied from
//!   `../shared/anchors/acados/RESULTS.md`), RTI and SQP.
//! - Wind 0.05 .. 0.3 m g on the line: max and final error reported
//!   (`-- --nocapture`) and checked against the anchor's to 5 mm.
//! - Infeasible fast circle (RTI): no flip, no ground hit, reported as not
//!   trackable, back within 0.05 m at the final hover.
//! - The plant alone: free fall, hover, constant push and constant yaw
//!   torque against their analytic solutions.
//!
//! And on the `physics` plant (rapier3d): line and circle per-axis RMSE
//! within (5.9, 5.9, 4.2) and (24, 23, 11) mm, no flip, no ground
//! penetration beyond the contact tolerance; its free fall, hover, ground
//! rest, rotor clipping, yaw drag torque, motor lag and sensor noise.
//!
//! Plus the report (JSON fields, CSV, PNGs) and scenario files.

use std::path::Path;

use kestrel::nalgebra::Vector3;
use serde_json::Value;

use kestrel_app::models::quadrotor::{self, state};
use kestrel_app::report::{self, Summary};
use kestrel_app::sim::physics::{PhysicsPlant, PhysicsSettings};
use kestrel_app::sim::plant::{Disturbance, Input, Plant, Rk4Plant, State, default_parameters, rest_state};
use kestrel_app::sim::scenario::{self, PlantKind, Scenario, ScenarioFile};
use kestrel_app::sim::{ClosedLoopConfig, SolverMode, StepStatus, fly_rk4};
use kestrel_app::spec::BenchmarkSpec;

fn anchor() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/acados_anchor_rmse.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("anchor copy")).expect("anchor json")
}

fn anchor_mode(mode: SolverMode) -> &'static str {
    match mode {
        SolverMode::Sqp => "SQP",
        SolverMode::Rti => "SQP_RTI",
    }
}

fn fly(name: &str, mode: SolverMode) -> Summary {
    let spec = BenchmarkSpec::builtin();
    let scenarios = Scenario::builtin(&spec, name, None).expect("built-in scenario");
    assert_eq!(scenarios.len(), 1);
    let config = ClosedLoopConfig::from_spec(&spec, mode);
    let log = fly_rk4(&config, &scenarios[0], |_, _| {}).expect("closed loop");
    Summary::of(&log)
}

/// The closed loop with the Riccati engine equals the one with Clarabel
/// (the oracle) within 1 % per axis.
#[test]
fn riccati_and_clarabel_closed_loops_agree() {
    let spec = BenchmarkSpec::builtin();
    let scenario = Scenario::builtin(&spec, "circle", None).unwrap().remove(0);
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let run = |solver: quadrotor::Solver| {
        let mut plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &scenario.trajectory.start()).unwrap();
        Summary::of(&kestrel_app::sim::fly(&config, &scenario, solver, &mut plant, |_, _| {}).unwrap())
    };
    let riccati = run(config.riccati_solver().unwrap());
    let clarabel = run(config.clarabel_solver().unwrap());
    for axis in 0..3 {
        let (a, b) = (riccati.rmse_m[axis], clarabel.rmse_m[axis]);
        println!("axis {axis}: RMSE riccati {:.5} mm, clarabel {:.5} mm", a * 1e3, b * 1e3);
        assert!((a - b).abs() <= 0.01 * b, "axis {axis}: {a} vs {b}");
    }
}

/// Per-axis RMSE within 5 % or 0.05 mm of the anchor.
fn check_against_anchor(name: &str, mode: SolverMode) {
    let s = fly(name, mode);
    let a = anchor();
    let want = &a["tracking"][anchor_mode(mode)][name]["rmse_mm"];
    let got = s.rmse_m.map(|v| v * 1e3);
    println!(
        "{name} {mode}: RMSE (mm) kestrel {:.3} / {:.3} / {:.3}, acados {want}; max e {:.4} m; solve ms p50 {:.2}",
        got[0], got[1], got[2], s.max_error_m, s.solve_ms.p50
    );
    for axis in 0..3 {
        let w = want[axis].as_f64().unwrap();
        let tol = (0.05 * w).max(0.05);
        assert!(
            (got[axis] - w).abs() <= tol,
            "{name} {mode} axis {axis}: RMSE {:.4} mm, anchor {w} mm (tolerance {tol:.3} mm)",
            got[axis]
        );
    }
    assert!(!s.lost && !s.flipped && !s.diverged, "{name} {mode}: {s:?}");
    assert_eq!(s.failed_steps, 0);
    assert_eq!(s.steps, (s.duration_s / 0.01).round() as usize);
}

#[test]
fn rti_line_matches_acados() {
    check_against_anchor("line", SolverMode::Rti);
}

#[test]
fn rti_circle_matches_acados() {
    check_against_anchor("circle", SolverMode::Rti);
}

#[test]
fn rti_lemniscate_matches_acados() {
    check_against_anchor("lemniscate", SolverMode::Rti);
}

#[test]
fn sqp_line_matches_acados() {
    check_against_anchor("line", SolverMode::Sqp);
}

#[test]
fn sqp_circle_matches_acados() {
    check_against_anchor("circle", SolverMode::Sqp);
}

#[test]
fn sqp_lemniscate_matches_acados() {
    check_against_anchor("lemniscate", SolverMode::Sqp);
}

/// The wind sweep on the line (the nominal controller keeps an offset that
/// grows with the force).
#[test]
fn rti_wind_sweep_reports_offset() {
    let spec = BenchmarkSpec::builtin();
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let a = anchor();
    let runs = Scenario::builtin(&spec, "wind", None).unwrap();
    assert_eq!(runs.iter().map(|r| r.wind_fraction.unwrap()).collect::<Vec<_>>(), [0.05, 0.1, 0.2, 0.3]);
    let mut last_final = 0.0;
    for sc in &runs {
        let s = Summary::of(&fly_rk4(&config, sc, |_, _| {}).unwrap());
        let f = sc.wind_fraction.unwrap();
        let key = format!("{f}");
        let want = &a["wind"]["SQP_RTI"][key.as_str()];
        let (want_max, want_final) = (want["max_err_m"].as_f64().unwrap(), want["final_err_m"].as_f64().unwrap());
        println!(
            "wind {f:.2} m g (rti): max e {:.4} m (acados {want_max}), final e {:.4} m (acados {want_final}), max tilt {:.1} deg",
            s.max_error_m, s.final_error_m, s.max_tilt_deg
        );
        assert!((s.max_error_m - want_max).abs() < 5e-3, "wind {f}: max error {}", s.max_error_m);
        assert!((s.final_error_m - want_final).abs() < 5e-3, "wind {f}: final error {}", s.final_error_m);
        assert!(!s.lost && !s.flipped);
        assert!(s.final_error_m > last_final, "the offset grows with the force");
        // The wind is not in the model, so every measurement is off the
        // prediction; the hot start must still finish without factorising.
        assert_eq!(s.failed_steps, 0, "wind {f}: a failed step would count as no factorisation");
        let factorizations = s.feedback_factorizations.as_ref().unwrap();
        println!(
            "wind {f:.2} m g: feedback factorisations mean {:.3}, max {}",
            factorizations.mean, factorizations.max
        );
        assert!(factorizations.mean < 0.05, "wind {f}: {factorizations:?} factorisations per feedback");
        last_final = s.final_error_m;
    }
}

/// The infeasible fast circle with RTI.
#[test]
fn rti_infeasible_circle_survives_and_recovers() {
    let spec = BenchmarkSpec::builtin();
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let sc = &Scenario::builtin(&spec, "infeasible", None).unwrap()[0];
    let log = fly_rk4(&config, sc, |_, _| {}).unwrap();
    let s = Summary::of(&log);
    println!(
        "infeasible (rti): RMSE {:.1} / {:.1} / {:.1} mm, max e {:.3} m, lost at {:?} s, flipped {}, max tilt {:.1} deg, \
         min z {:.4} m, final e {:.2e} m, saturated steps {} of {}",
        s.rmse_m[0] * 1e3,
        s.rmse_m[1] * 1e3,
        s.rmse_m[2] * 1e3,
        s.max_error_m,
        s.t_lost_s,
        s.flipped,
        s.max_tilt_deg,
        s.min_altitude_m,
        s.final_error_m,
        s.saturation.any,
        s.steps
    );
    assert!(!s.flipped && s.max_tilt_deg < 90.0, "flipped: max tilt {} deg", s.max_tilt_deg);
    assert!(!s.diverged);
    // It starts on the ground (z = 0) and must not go below it (beyond 5 cm).
    assert!(s.min_altitude_m > -0.05, "ground hit: min z {}", s.min_altitude_m);
    // The reference is not trackable: the error exceeds the 0.5 m threshold during the lap ...
    assert!(s.lost && !s.trackable, "{s:?}");
    let t_lost = s.t_lost_s.unwrap();
    assert!((1.0..2.5).contains(&t_lost), "lost at {t_lost} s (anchor: 1.65 s)");
    assert!(s.saturation.any > 50, "the inputs saturate");
    // ... and the error is back below 0.05 m once the reference is a hover again.
    assert!(s.final_error_m < 0.05, "final error {}", s.final_error_m);
    let hover_from = 1.0 + 1.5; // ascent + lap
    let settled = log.samples.iter().filter(|x| x.t > hover_from + 1.5).all(|x| x.position_error().norm() < 0.05);
    assert!(settled, "back within 0.05 m in the last 1.5 s of the hover");
}

/// The `rk4` plant with a sensor that scales the measured quaternion at
/// some control steps.
struct SkewedAttitude {
    plant: Rk4Plant,
    /// Control steps so far (one measurement each).
    step: usize,
    /// `(step, factor)`: the measured quaternion times `factor` at `step`.
    skew: Vec<(usize, f64)>,
}

impl Plant for SkewedAttitude {
    fn name(&self) -> &'static str {
        self.plant.name()
    }
    fn state(&self) -> State {
        self.plant.state()
    }
    fn measurement(&mut self) -> State {
        let mut x = self.plant.measurement();
        if let Some(&(_, factor)) = self.skew.iter().find(|(at, _)| *at == self.step) {
            x.fixed_rows_mut::<4>(state::QW).scale_mut(factor);
        }
        self.step += 1;
        x
    }
    fn time(&self) -> f64 {
        self.plant.time()
    }
    fn plant_step(&self) -> f64 {
        self.plant.plant_step()
    }
    fn step(&mut self, u: &Input, f_ext: &Vector3<f64>) -> Result<(), kestrel_app::sim::SimError> {
        self.plant.step(u, f_ext)
    }
}

/// A measured quaternion within 1e-3 of unit length is normalised and the
/// step solved; a farther one fails that step (message in the log, the
/// controller's fallback input applied) and the run goes on.
#[test]
fn a_measured_attitude_far_from_unit_length_fails_only_its_step() {
    let spec = BenchmarkSpec::builtin();
    let mut sc = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    sc.duration = 0.3;
    for mode in [SolverMode::Rti, SolverMode::Sqp] {
        let config = ClosedLoopConfig::from_spec(&spec, mode);
        let fly_with = |skew: Vec<(usize, f64)>| {
            let plant = Rk4Plant::at_rest(&config.ocp.params, config.plant_step, &sc.trajectory.start()).unwrap();
            let mut plant = SkewedAttitude { plant, step: 0, skew };
            kestrel_app::sim::fly(&config, &sc, config.riccati_solver().unwrap(), &mut plant, |_, _| {}).unwrap()
        };
        let clean = fly_with(Vec::new());
        let log = fly_with(vec![(10, 1.0005), (20, 0.5), (21, f64::NAN)]);
        assert_eq!(log.steps.len(), 30, "{mode}: the run goes on");
        let failed: Vec<usize> = (0..30).filter(|&i| log.steps[i].status == StepStatus::Failed).collect();
        assert_eq!(failed, [20, 21], "{mode}");
        assert_eq!(Summary::of(&log).failed_steps, 2);
        let (steps, messages): (Vec<usize>, Vec<&str>) = log.errors.iter().map(|(i, e)| (*i, e.as_str())).unzip();
        assert_eq!(steps, [20, 21], "{mode}: {messages:?}");
        for (message, norm) in messages.iter().zip(["norm 0.5", "norm NaN"]) {
            assert!(
                message.contains("quaternion of the measured state")
                    && message.contains(norm)
                    && message.contains("rejected"),
                "{mode}: {message}"
            );
        }
        // The fallback input: finite, in the box, close to what the clean run flew.
        for i in [20, 21] {
            let u = log.steps[i].u;
            assert!((0..4).all(|j| u[j].is_finite() && (log.lbu[j]..=log.ubu[j]).contains(&u[j])), "{mode}: {u}");
            assert!((u - clean.steps[i].u).amax() < 0.5, "{mode}: step {i}: {u} vs {}", clean.steps[i].u);
        }
        // Two steps on the last plan barely move the vehicle.
        let final_gap = (log.samples[30].x - clean.samples[30].x).fixed_rows::<3>(0).norm();
        assert!(!log.diverged && final_gap < 1e-3, "{mode}: {final_gap} m from the clean run");
    }
    // A plant that starts in such an attitude is refused before the flight.
    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let mut x0 = rest_state(&sc.trajectory.start());
    x0[state::QW] = 0.5;
    let mut plant = Rk4Plant::new(&config.ocp.params, config.plant_step, &x0).unwrap();
    let err = kestrel_app::sim::fly(&config, &sc, config.riccati_solver().unwrap(), &mut plant, |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("quaternion of the initial plant state has norm 0.5"), "{err}");
}

/// Free fall from rest: r = -g t^2 / 2, v = -g t (RK4 is exact for this
/// quadratic), attitude untouched.
#[test]
fn plant_free_fall_is_analytic() {
    let p = default_parameters();
    let g = p[quadrotor::param::GRAVITY];
    let mut plant = Rk4Plant::at_rest(&p, 1e-3, &Vector3::new(0.3, -0.2, 5.0)).unwrap();
    plant.advance(&Input::zeros(), 1.0, &Disturbance::None).unwrap();
    let x = plant.state();
    let t = plant.time();
    assert!((t - 1.0).abs() < 1e-12);
    assert!((x[state::PZ] - (5.0 - 0.5 * g * t * t)).abs() < 1e-12, "z = {}", x[state::PZ]);
    assert!((x[state::VZ] + g * t).abs() < 1e-12);
    assert!((x[state::PX] - 0.3).abs() < 1e-15 && (x[state::PY] + 0.2).abs() < 1e-15);
    assert_eq!(x[state::QW], 1.0);
    assert!(x.fixed_rows::<3>(state::WX).amax() == 0.0);
}

/// Hover thrust keeps the vehicle still.
#[test]
fn plant_hover_stays_put() {
    let p = default_parameters();
    let hover = p[quadrotor::param::MASS] * p[quadrotor::param::GRAVITY];
    let r0 = Vector3::new(1.0, 2.0, 3.0);
    let mut plant = Rk4Plant::at_rest(&p, 1e-3, &r0).unwrap();
    plant.advance(&Input::new(hover, 0.0, 0.0, 0.0), 10.0, &Disturbance::None).unwrap();
    let x = plant.state();
    assert!((x - rest_state(&r0)).amax() < 1e-12, "drift {}", (x - rest_state(&r0)).amax());
}

/// A constant world force on the plant: x = F t^2 / (2 m) at hover thrust.
#[test]
fn plant_constant_push_is_analytic() {
    let p = default_parameters();
    let m = p[quadrotor::param::MASS];
    let hover = m * p[quadrotor::param::GRAVITY];
    let f = Vector3::new(0.1 * hover, -0.05 * hover, 0.0);
    let mut plant = Rk4Plant::at_rest(&p, 1e-3, &Vector3::zeros()).unwrap();
    plant.advance(&Input::new(hover, 0.0, 0.0, 0.0), 2.0, &Disturbance::Constant(f)).unwrap();
    let x = plant.state();
    let want = f / m * 2.0 * 2.0 / 2.0;
    assert!((x.fixed_rows::<3>(state::PX) - want).amax() < 1e-12);
    assert!((x.fixed_rows::<3>(state::VX) - f / m * 2.0).amax() < 1e-12);
}

/// A constant yaw torque: w_z = a t, yaw = a t^2 / 2 (q = (cos, 0, 0, sin) of
/// half of it); checks the re-normalised quaternion integration.
#[test]
fn plant_yaw_spin_up_is_analytic() {
    let p = default_parameters();
    let hover = p[quadrotor::param::MASS] * p[quadrotor::param::GRAVITY];
    let tz = 1e-5;
    let a = tz / p[quadrotor::param::IZZ];
    let mut plant = Rk4Plant::at_rest(&p, 1e-3, &Vector3::zeros()).unwrap();
    plant.advance(&Input::new(hover, 0.0, 0.0, tz), 1.0, &Disturbance::None).unwrap();
    let x: State = plant.state();
    let yaw = 0.5 * a * 1.0;
    assert!((x[state::WZ] - a).abs() < 1e-12);
    assert!((x[state::QW] - (0.5 * yaw).cos()).abs() < 1e-9, "qw {} vs {}", x[state::QW], (0.5 * yaw).cos());
    assert!((x[state::QZ] - (0.5 * yaw).sin()).abs() < 1e-9);
    assert!((x.fixed_rows::<4>(state::QW).norm() - 1.0).abs() < 1e-15);
    assert!(x.fixed_rows::<3>(state::PX).amax() < 1e-12, "pure yaw does not move it");
}

#[test]
fn plant_rejects_bad_timing() {
    let p = default_parameters();
    let mut plant = Rk4Plant::at_rest(&p, 1e-3, &Vector3::zeros()).unwrap();
    assert!(plant.advance(&Input::zeros(), 0.0105, &Disturbance::None).is_err());
    assert!(Rk4Plant::at_rest(&p, 0.0, &Vector3::zeros()).is_err());
}

#[test]
fn gust_profile() {
    let d = Disturbance::Gust { base: Vector3::x(), peak: Vector3::y() * 2.0, start: 1.0, duration: 2.0 };
    assert_eq!(d.force(0.5), Vector3::x());
    assert!((d.force(2.0) - Vector3::new(1.0, 2.0, 0.0)).amax() < 1e-15);
    assert!((d.force(3.0) - Vector3::x()).amax() < 1e-15);
    assert!((d.max_magnitude() - 5f64.sqrt()).abs() < 1e-15);
}

/// A constant wind with `start` is zero before it and the force from it on,
/// from a scenario file too; a negative start is an error naming the key.
#[test]
fn wind_from_a_start_time() {
    let d = Disturbance::From { force: Vector3::new(0.3, 0.0, 0.0), start: 1.0 };
    assert_eq!(d.force(0.999), Vector3::zeros());
    assert_eq!(d.force(1.0), Vector3::new(0.3, 0.0, 0.0));
    assert_eq!(d.max_magnitude(), 0.3);
    let text = "trajectory = \"line\"\n[disturbance]\nkind = \"constant\"\nforce = [0.3, 0.0, 0.0]\nstart = 1.0\n";
    let file = ScenarioFile::parse(text, "t.toml", None).unwrap();
    assert_eq!(file.scenarios[0].disturbance, d);
    let bad = ScenarioFile::parse(&text.replace("start = 1.0", "start = -1.0"), "t.toml", None).unwrap_err();
    assert!(bad.to_string().contains("disturbance.start"), "{bad}");
}

/// The summary JSON has the documented fields; the CSV and the PNGs are written.
#[test]
fn report_json_csv_and_plots() {
    let spec = BenchmarkSpec::builtin();
    let mut sc = Scenario::builtin(&spec, "circle", None).unwrap().remove(0);
    sc.duration = 0.3;
    for mode in [SolverMode::Rti, SolverMode::Sqp] {
        let config = ClosedLoopConfig::from_spec(&spec, mode);
        let mut calls = 0;
        let log = fly_rk4(&config, &sc, |i, m| {
            calls += 1;
            assert!(i <= m && m == 30);
        })
        .unwrap();
        assert_eq!(calls, 30);
        assert_eq!(log.samples.len(), 31);
        let s = Summary::of(&log);
        let json: Value = serde_json::to_value(&s).unwrap();
        for key in [
            "scenario",
            "solver",
            "plant",
            "rmse_m",
            "max_error_m",
            "final_error_m",
            "solve_ms",
            "sqp_iterations",
            "qp_iterations",
            "lost",
            "flipped",
            "max_tilt_deg",
        ] {
            assert!(json.get(key).is_some(), "missing `{key}` in {json}");
        }
        for key in ["mean", "std", "p50", "p99", "max"] {
            assert!(json["solve_ms"][key].is_number());
        }
        assert!(json["sqp_iterations"]["mean"].is_number() && json["qp_iterations"]["max"].is_number());
        assert_eq!(json["rmse_m"].as_array().unwrap().len(), 3);
        assert_eq!(json["scenario"], "circle");
        assert_eq!(json["plant"], "rk4");
        assert_eq!(json["status"], "completed");
        assert!(!json.to_string().contains("null"), "the summary holds a null: {json}");
        match mode {
            SolverMode::Rti => {
                assert_eq!(json["solver"], "rti");
                assert!(json["prepare_ms"]["p50"].is_number() && json["feedback_ms"]["p99"].is_number());
                assert_eq!(s.sqp_iterations.max, 1);
            }
            SolverMode::Sqp => {
                assert_eq!(json["solver"], "sqp");
                assert!(json.get("prepare_ms").is_none(), "an RTI-only number is absent, not null");
                assert!(s.sqp_iterations.max >= 1);
            }
        }

        let mut csv = Vec::new();
        report::write_csv(&log, &mut csv).unwrap();
        let text = String::from_utf8(csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 32);
        assert_eq!(lines[0], report::CSV_COLUMNS.join(","));
        assert!(lines.iter().all(|l| l.split(',').count() == report::CSV_COLUMNS.len()));

        let table = report::markdown_table(&[s]);
        assert!(table.lines().count() == 3 && table.contains("| circle |"));
    }

    let config = ClosedLoopConfig::from_spec(&spec, SolverMode::Rti);
    let log = fly_rk4(&config, &sc, |_, _| {}).unwrap();
    let dir = std::env::temp_dir().join(format!("kestrel-closed-loop-plots-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let files = report::plot::write_all(&log, &dir).unwrap();
    let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    for want in
        ["position.png", "velocity.png", "attitude.png", "rates.png", "inputs.png", "path.png", "solve_time.png"]
    {
        assert!(names.iter().any(|n| n == want), "{want} not written: {names:?}");
    }
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 10_000, "{} is not a PNG", f.display());
    }
    // Nothing but the plots: no temporary file is left behind.
    let mut written = names.clone();
    written.sort();
    assert_eq!(entries(&dir), written);
    std::fs::remove_dir_all(&dir).ok();
}

/// The names in `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

/// A plot that cannot be put in place fails the report with the file
/// system's error and leaves neither a partial PNG nor a temporary file;
/// the plots before it are whole.
#[test]
fn a_plot_that_cannot_be_written_leaves_nothing_behind() {
    let spec = BenchmarkSpec::builtin();
    let mut sc = Scenario::builtin(&spec, "line", None).unwrap().remove(0);
    sc.duration = 0.05;
    let log = fly_rk4(&ClosedLoopConfig::from_spec(&spec, SolverMode::Rti), &sc, |_, _| {}).unwrap();
    let dir = std::env::temp_dir().join(format!("kestrel-closed-loop-blocked-plot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A folder where the second plot goes: drawing succeeds, the rename fails
    // (also when the tests run as root, unlike a read-only folder).
    std::fs::create_dir_all(dir.join("velocity.png")).unwrap();
    let err = report::plot::write_all(&log, &dir).unwrap_err();
    assert!(!err.is_empty());
    assert_eq!(entries(&dir), ["position.png", "velocity.png"]);
    assert!(dir.join("velocity.png").is_dir(), "the folder in the way is untouched");
    let first = std::fs::read(dir.join("position.png")).unwrap();
    assert!(first.starts_with(b"\x89PNG\r\n\x1a\n") && first.len() > 10_000);
    // A folder that cannot be created: nothing at all.
    let missing = dir.join("position.png").join("below-a-file");
    assert!(report::plot::write_all(&log, &missing).is_err());
    assert_eq!(entries(&dir), ["position.png", "velocity.png"]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn builtin_scenarios_are_the_spec_sections() {
    let spec = BenchmarkSpec::builtin();
    for name in scenario::BUILTIN {
        let runs = Scenario::builtin(&spec, name, None).unwrap();
        assert!(!runs.is_empty());
        for r in &runs {
            assert!((r.duration - r.trajectory.duration()).abs() < 1e-12);
        }
    }
    let wind = Scenario::builtin(&spec, "wind", Some(0.5)).unwrap();
    assert_eq!(wind.len(), 1);
    let weight = spec.vehicle.hover_thrust();
    assert!((wind[0].disturbance.force(0.0) - Vector3::new(0.5 * weight, 0.0, 0.0)).amax() < 1e-15);
    let err = Scenario::builtin(&spec, "nosuch", None).unwrap_err().to_string();
    assert!(err.contains("nosuch") && err.contains("circle"), "{err}");
    assert!(Scenario::builtin(&spec, "wind", Some(f64::NAN)).is_err());
}

#[test]
fn scenario_files_in_the_repo_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let file = ScenarioFile::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!file.scenarios.is_empty());
            n += 1;
        }
    }
    assert!(n >= 2, "expected example scenario files in scenarios/");
}

#[test]
fn a_scenario_file_without_a_spec_flies_with_the_command_lines() {
    let mut given = BenchmarkSpec::builtin();
    given.ocp.horizon_steps = 10;
    let text = "name = \"x\"\ntrajectory = \"line\"\n";
    let file = ScenarioFile::parse_with(text, "x.toml", None, Some(&given)).unwrap();
    assert_eq!(file.spec, given);
    assert_eq!(ScenarioFile::parse(text, "x.toml", None).unwrap().spec, BenchmarkSpec::builtin());
    // A file that names a spec of its own as well is refused, not overridden.
    let named = format!("spec = \"builtin\"\n{text}");
    let e = ScenarioFile::parse_with(&named, "x.toml", None, Some(&given)).unwrap_err().to_string();
    assert!(e.contains("`spec`") && e.contains("--spec") && e.contains("x.toml"), "{e}");
    assert_eq!(ScenarioFile::parse(&named, "x.toml", None).unwrap().spec, BenchmarkSpec::builtin());
}

#[test]
fn scenario_file_errors_name_the_key() {
    let parse = |text: &str| ScenarioFile::parse(text, "test.toml", None).unwrap_err().to_string();
    let e = parse("trajectory = \"line\"\nplnt = \"rk4\"\n");
    assert!(e.contains("plnt") && e.contains("test.toml"), "{e}");
    let e = parse("trajectory = \"nosuch\"\n");
    assert!(e.contains("`trajectory`") && e.contains("nosuch"), "{e}");
    let e = parse("trajectory = \"line\"\nplant = \"mujoco\"\n");
    assert!(e.contains("`plant`"), "{e}");
    let e = parse("trajectory = \"line\"\nduration = -1.0\n");
    assert!(e.contains("`duration`"), "{e}");
    let e = parse("trajectory = \"line\"\n[disturbance]\nkind = \"gust\"\npeak = [0.0, 0.1, 0.0]\nstart = 1.0\n");
    assert!(e.contains("disturbance.duration"), "{e}");
    let e = parse("trajectory = \"line\"\n[disturbance]\nkind = \"constant\"\nfraction = 0.1\n");
    assert!(e.contains("disturbance.direction"), "{e}");
    let e = parse("trajectory = \"line\"\n[disturbance]\nkind = \"storm\"\n");
    assert!(e.contains("disturbance.kind") && e.contains("storm"), "{e}");
    let e = parse("trajectory = 3\n");
    assert!(e.contains("trajectory"), "{e}");

    let ok = ScenarioFile::parse(
        "name = \"x\"\ntrajectory = \"line\"\nsolver = \"sqp\"\nduration = 1.0\n[disturbance]\nkind = \"constant\"\nforce = [0.01, 0.0, 0.0]\n",
        "ok.toml",
        None,
    )
    .unwrap();
    assert_eq!(ok.solver, Some(SolverMode::Sqp));
    assert_eq!(ok.scenarios.len(), 1);
    assert_eq!(ok.scenarios[0].name, "x");
    assert_eq!(ok.scenarios[0].duration, 1.0);
    assert_eq!(ok.scenarios[0].disturbance, Disturbance::Constant(Vector3::new(0.01, 0.0, 0.0)));
}

// ---------------------------------------------------------------------------
// physics plant
// ---------------------------------------------------------------------------

/// Contact tolerance of the ground (m): rapier lets a resting body sink by
/// its allowed linear error (~0.1 mm here).
const CONTACT_TOLERANCE: f64 = 1e-3;

fn physics_at(z: f64, settings: PhysicsSettings) -> PhysicsPlant {
    let spec = BenchmarkSpec::builtin();
    PhysicsPlant::at_rest(&spec.vehicle, spec.closed_loop.plant_step, &Vector3::new(0.2, -0.1, z), settings).unwrap()
}

fn fly_physics(name: &str, mode: SolverMode) -> Summary {
    let spec = BenchmarkSpec::builtin();
    let mut sc = Scenario::builtin(&spec, name, None).unwrap().remove(0);
    sc.plant = PlantKind::Physics;
    let config = ClosedLoopConfig::from_spec(&spec, mode);
    let solver = config.riccati_solver().unwrap();
    let mut plant =
        PhysicsPlant::at_rest(&spec.vehicle, config.plant_step, &sc.trajectory.start(), PhysicsSettings::default())
            .unwrap();
    Summary::of(&kestrel_app::sim::fly(&config, &sc, solver, &mut plant, |_, _| {}).unwrap())
}

fn check_physics_bounds(name: &str, mode: SolverMode, bound: [f64; 3]) {
    let s = fly_physics(name, mode);
    let got = s.rmse_m.map(|v| v * 1e3);
    println!(
        "physics {name} {mode}: RMSE {:.2} / {:.2} / {:.2} mm (bound {bound:?}), max e {:.4} m, min z {:.5} m, flipped {}",
        got[0], got[1], got[2], s.max_error_m, s.min_altitude_m, s.flipped
    );
    assert_eq!(s.plant, "physics");
    for a in 0..3 {
        assert!(got[a] <= bound[a], "{name} {mode} axis {a}: {} mm > {} mm", got[a], bound[a]);
    }
    assert!(!s.flipped && !s.lost && !s.diverged);
    assert!(s.min_altitude_m > -CONTACT_TOLERANCE, "ground penetration: min z {}", s.min_altitude_m);
}

#[test]
fn physics_rti_line_within_rmse_bounds() {
    check_physics_bounds("line", SolverMode::Rti, [5.9, 5.9, 4.2]);
}

#[test]
fn physics_rti_circle_within_rmse_bounds() {
    check_physics_bounds("circle", SolverMode::Rti, [24.0, 23.0, 11.0]);
}

#[test]
fn physics_sqp_line_within_rmse_bounds() {
    check_physics_bounds("line", SolverMode::Sqp, [5.9, 5.9, 4.2]);
}

#[test]
fn physics_sqp_circle_within_rmse_bounds() {
    check_physics_bounds("circle", SolverMode::Sqp, [24.0, 23.0, 11.0]);
}

/// Free fall: rapier's semi-implicit Euler is first order, z is off by at
/// most g t dt / 2 from -g t^2 / 2 (v exact).
#[test]
fn physics_free_fall_is_analytic_to_first_order() {
    let mut plant = physics_at(5.0, PhysicsSettings::default());
    plant.advance(&Input::zeros(), 1.0, &Disturbance::None).unwrap();
    let x = plant.state();
    let g = 9.81;
    assert!((x[state::VZ] + g).abs() < 1e-9, "vz {}", x[state::VZ]);
    let dz = x[state::PZ] - (5.0 - 0.5 * g);
    assert!(dz.abs() <= 0.5 * g * 1.0 * 1e-3 + 1e-9, "z off by {dz}");
    assert!((x[state::PX] - 0.2).abs() < 1e-12 && (x[state::PY] + 0.1).abs() < 1e-12);
    assert!((x[state::QW] - 1.0).abs() < 1e-12);
}

#[test]
fn physics_hover_stays_put() {
    let spec = BenchmarkSpec::builtin();
    let mut plant = physics_at(1.0, PhysicsSettings::default());
    let x0 = plant.state();
    plant.advance(&Input::new(spec.vehicle.hover_thrust(), 0.0, 0.0, 0.0), 5.0, &Disturbance::None).unwrap();
    assert!((plant.state() - x0).amax() < 1e-9, "drift {}", (plant.state() - x0).amax());
}

/// At rest on the ground with idle rotors: it stays there, within the contact tolerance.
#[test]
fn physics_rests_on_the_ground() {
    let mut plant = physics_at(0.0, PhysicsSettings::default());
    plant.advance(&Input::zeros(), 2.0, &Disturbance::None).unwrap();
    let x = plant.state();
    assert!(x[state::PZ].abs() < CONTACT_TOLERANCE, "z {}", x[state::PZ]);
    assert!(x.fixed_rows::<3>(state::VX).amax() < 1e-6);
    // Half the weight does not lift it either.
    let spec = BenchmarkSpec::builtin();
    plant.advance(&Input::new(0.5 * spec.vehicle.hover_thrust(), 0.0, 0.0, 0.0), 1.0, &Disturbance::None).unwrap();
    assert!(plant.state()[state::PZ].abs() < CONTACT_TOLERANCE);
}

/// Rotor thrusts are the inverse mixer of the command clipped to [0, F_max];
/// the yaw torque is the rotor drag (km/kf) Σ ±F_i.
#[test]
fn physics_rotors_clip_and_make_the_yaw_torque() {
    let spec = BenchmarkSpec::builtin();
    let v = &spec.vehicle;
    let plant = physics_at(1.0, PhysicsSettings::default());
    let f_max = v.f_max();
    assert_eq!(plant.commanded_thrusts(&Input::new(10.0, 0.0, 0.0, 0.0)), [f_max; 4]);
    assert_eq!(plant.commanded_thrusts(&Input::new(-1.0, 0.0, 0.0, 0.0)), [0.0; 4]);
    let f = plant.commanded_thrusts(&Input::new(0.2, 0.0, 0.0, 1e-3));
    let want = v.inverse_mixer() * kestrel::nalgebra::Vector4::new(0.2, 0.0, 0.0, 1e-3);
    for i in 0..4 {
        assert!((f[i] - want[i]).abs() < 1e-15);
    }
    // A yaw command spins it up at tz / Izz (no other motion).
    let mut plant = physics_at(1.0, PhysicsSettings::default());
    let tz = 2e-4;
    plant.advance(&Input::new(v.hover_thrust(), 0.0, 0.0, tz), 0.1, &Disturbance::None).unwrap();
    let x = plant.state();
    let want_wz = tz / v.inertia[2] * 0.1;
    assert!((x[state::WZ] - want_wz).abs() < 1e-6 * want_wz.abs().max(1.0), "wz {} vs {want_wz}", x[state::WZ]);
    assert!(x[state::WX].abs() < 1e-9 && x[state::WY].abs() < 1e-9);
    // A roll command: wx = tx / Ixx t.
    let mut plant = physics_at(1.0, PhysicsSettings::default());
    let tx = 1e-4;
    plant.advance(&Input::new(v.hover_thrust(), tx, 0.0, 0.0), 0.05, &Disturbance::None).unwrap();
    let want_wx = tx / v.inertia[0] * 0.05;
    assert!((plant.state()[state::WX] - want_wx).abs() < 1e-3 * want_wx, "wx {}", plant.state()[state::WX]);
}

#[test]
fn physics_motor_lag_and_sensor_noise() {
    let spec = BenchmarkSpec::builtin();
    let hover = Input::new(spec.vehicle.hover_thrust(), 0.0, 0.0, 0.0);
    // From idle on the ground, thrust reaches 1 - 1/e of the command after one time constant.
    let tau = 0.03;
    let mut plant = physics_at(0.0, PhysicsSettings { motor_time_constant: Some(tau), ..PhysicsSettings::default() });
    plant.advance(&hover, tau, &Disturbance::None).unwrap();
    let f = plant.rotor_thrusts()[0];
    let want = spec.vehicle.hover_thrust() / 4.0 * (1.0 - (-1.0f64).exp());
    assert!((f - want).abs() < 1e-12, "lagged thrust {f} vs {want}");

    let sigma = [1e-3, 1e-2, 1e-3, 1e-2];
    let mut noisy = physics_at(1.0, PhysicsSettings { sensor_noise: Some(sigma), ..PhysicsSettings::default() });
    let truth = noisy.state();
    let n = 2000;
    let mut sum_sq = 0.0;
    for _ in 0..n {
        let m = noisy.measurement();
        sum_sq += (m[state::PX] - truth[state::PX]).powi(2);
        assert!((m.fixed_rows::<4>(state::QW).norm() - 1.0).abs() < 1e-12);
    }
    let std = (sum_sq / n as f64).sqrt();
    assert!((std - sigma[0]).abs() < 0.1 * sigma[0], "position noise std {std}");
    assert_eq!(noisy.state(), truth, "noise is on the measurement only");
    // Off by default: the measurement is the state.
    let mut exact = physics_at(1.0, PhysicsSettings::default());
    assert_eq!(exact.measurement(), exact.state());
}
