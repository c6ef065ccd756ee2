//! The reference trajectories against the anchor's samples
//! (`data/benchmark/reference/trajectory_samples.json`, written by
//! `anchors/acados/write_samples.py` from the same toml), and the errors of
//! the spec loader.

use std::path::Path;

use kestrel_app::spec::{BenchmarkSpec, SpecError};
use kestrel_app::trajectory::Trajectory;
use rand::{Rng, SeedableRng, rngs::StdRng};
use serde::Deserialize;

#[derive(Deserialize)]
struct Samples {
    trajectories: std::collections::BTreeMap<String, Sampled>,
}

#[derive(Deserialize)]
struct Sampled {
    duration: f64,
    t: Vec<f64>,
    r: Vec<[f64; 3]>,
    v: Vec<[f64; 3]>,
}

fn samples() -> Samples {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/reference/trajectory_samples.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_trajectory_matches_the_anchor_samples() {
    let spec = BenchmarkSpec::builtin();
    let samples = samples();
    let names: Vec<&str> = samples.trajectories.keys().map(String::as_str).collect();
    assert_eq!(names, spec.trajectory_names(), "the samples cover exactly the toml's trajectories");
    for (name, s) in &samples.trajectories {
        let tr = spec.trajectory(name).unwrap();
        assert_eq!(tr.duration(), s.duration, "{name}: duration");
        assert!(s.t.len() == s.r.len() && s.t.len() == s.v.len(), "{name}: ragged samples");
        // The file samples one second past the end, to check the hold.
        assert!(*s.t.last().unwrap() >= s.duration + 1.0 - 1e-9, "{name}: samples stop early");
        let mut worst = (0.0_f64, 0.0_f64);
        for ((&t, r), v) in s.t.iter().zip(&s.r).zip(&s.v) {
            let p = tr.sample(t);
            for k in 0..3 {
                let (er, ev) = ((p.r[k] - r[k]).abs(), (p.v[k] - v[k]).abs());
                assert!(er <= 1e-12, "{name}: r[{k}]({t}) = {} vs {}", p.r[k], r[k]);
                assert!(ev <= 1e-12, "{name}: v[{k}]({t}) = {} vs {}", p.v[k], v[k]);
                worst = (worst.0.max(er), worst.1.max(ev));
            }
        }
        println!("{name}: {} samples, max |dr| {:.1e}, max |dv| {:.1e}", s.t.len(), worst.0, worst.1);
    }
}

#[test]
fn trajectories_start_at_their_first_sample_and_hold_at_rest() {
    let spec = BenchmarkSpec::builtin();
    for name in spec.trajectory_names() {
        let tr = spec.trajectory(name).unwrap();
        assert!((tr.sample(0.0).r - tr.start()).norm() < 1e-15, "{name}");
        assert_eq!(tr.sample(0.0).v.norm(), 0.0, "{name} starts at rest");
        assert_eq!(tr.yaw(), 0.0);
        let end = tr.sample(tr.duration());
        for dt in [0.01, 1.0, 100.0] {
            let p = tr.sample(tr.duration() + dt);
            assert_eq!(p.r, end.r, "{name}");
            assert_eq!(p.v.norm(), 0.0, "{name}");
        }
    }
}

/// Central difference of `r` at `t`.
fn fd_velocity(tr: &Trajectory, t: f64) -> kestrel::nalgebra::Vector3<f64> {
    let h = 1e-6;
    (tr.sample(t + h).r - tr.sample(t - h).r) / (2.0 * h)
}

#[test]
fn velocity_is_the_central_difference_of_position() {
    let spec = BenchmarkSpec::builtin();
    let mut rng = StdRng::seed_from_u64(0x006b_6573_7472_656c);
    for name in spec.trajectory_names() {
        let tr = spec.trajectory(name).unwrap();
        for _ in 0..2000 {
            let t = rng.random_range(-0.5..tr.duration() + 1.0);
            let (v, fd) = (tr.sample(t).v, fd_velocity(&tr, t));
            assert!((v - fd).amax() < 1e-6, "{name} at t = {t}: v {v:?} vs fd {fd:?}");
        }
    }
}

#[test]
fn unknown_trajectory_lists_the_known_names() {
    let err = BenchmarkSpec::builtin().trajectory("figure-nine").unwrap_err();
    assert!(matches!(err, SpecError::UnknownTrajectory { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("`figure-nine`"), "{msg}");
    for known in ["circle", "infeasible", "lemniscate", "line", "wind"] {
        assert!(msg.contains(known), "{msg}");
    }
}

const TOML: &str = include_str!("../data/benchmark/quadrotor.toml");

/// `TOML` with the first `from` replaced by `to`, parsed.
fn edited(from: &str, to: &str) -> SpecError {
    assert!(TOML.contains(from), "edit `{from}` does not apply");
    BenchmarkSpec::from_toml_str(&TOML.replacen(from, to, 1), "edited.toml").expect_err("edit must be rejected")
}

#[test]
fn malformed_toml_names_the_key() {
    // missing key
    let err = edited("mass = 0.027 ", "");
    assert!(matches!(err, SpecError::Parse { .. }), "{err:?}");
    assert_eq!(err.key(), Some("vehicle.mass"));
    assert!(err.to_string().contains("`vehicle.mass`") && err.to_string().contains("missing"), "{err}");
    // wrong type
    let err = edited("mass = 0.027 ", "mass = \"27 g\" ");
    let line = TOML[..TOML.find("mass = 0.027 ").unwrap()].matches('\n').count() + 1;
    assert!(matches!(err, SpecError::Parse { line: l, column: 8, .. } if l == line), "{err:?}");
    assert_eq!(err.key(), Some("vehicle.mass"));
    assert!(err.to_string().starts_with(&format!("edited.toml:{line}:8: `vehicle.mass`: invalid type")), "{err}");
    // negative mass
    let err = edited("mass = 0.027 ", "mass = -0.027 ");
    assert!(matches!(err, SpecError::Invalid { .. }), "{err:?}");
    assert_eq!(err.to_string(), "edited.toml: `vehicle.mass` must be positive and finite, got -0.027");
    // missing key of one trajectory kind
    let err = edited("move_duration = 2.0 ", "");
    assert_eq!(err.key(), Some("trajectory.line.move_duration"), "{err}");
    // unknown key
    let err = edited("radius = 1.0", "radius = 1.0\nradious = 1.0");
    assert_eq!(err.key(), Some("trajectory.circle.radious"), "{err}");
    // wrong type inside an array
    let err = edited("w_rate = [0.01, 0.01, 0.01]", "w_rate = [0.01, true, 0.01]");
    assert_eq!(err.key(), Some("ocp.w_rate[1]"), "{err}");
}

#[test]
fn load_names_the_file() {
    let dir = std::env::temp_dir().join(format!("kestrel-spec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, TOML.replacen("gravity = 9.81", "gravity = -9.81", 1)).unwrap();
    let err = BenchmarkSpec::load(&path).unwrap_err();
    std::fs::remove_dir_all(&dir).unwrap();
    let msg = err.to_string();
    assert!(msg.contains("bad.toml") && msg.contains("`vehicle.gravity`"), "{msg}");
}
