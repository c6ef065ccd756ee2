//! The `kestrel solve` command line, run as a user runs it: the built binary
//! on the acados reference vectors and on malformed instance files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

mod scratch;
use scratch::{Scratch, kestrel};

const NX: usize = 13;
const NU: usize = 4;
const REFERENCES: [&str; 4] = [
    "line_t0.50_nominal.json",
    "circle_t4.00_offset.json",
    "lemniscate_t3.00_offset.json",
    "circle_t0.50_saturated.json",
];

fn reference_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/benchmark/reference").join(name)
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn matrix(value: &Value, field: &str) -> Vec<Vec<f64>> {
    value[field]
        .as_array()
        .unwrap_or_else(|| panic!("`{field}` is not an array"))
        .iter()
        .map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect())
        .collect()
}

fn vector(value: &Value, field: &str) -> Vec<f64> {
    value[field]
        .as_array()
        .unwrap_or_else(|| panic!("`{field}` is not an array"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

fn assert_shape(m: &[Vec<f64>], rows: usize, cols: usize, what: &str) {
    assert_eq!(m.len(), rows, "{what} rows");
    assert!(m.iter().all(|r| r.len() == cols && r.iter().all(|v| v.is_finite())), "{what} columns");
}

fn solve_to_file(scratch: &Scratch, name: &str, extra: &[&str]) -> (Output, Value) {
    let input = reference_path(name);
    let out = scratch.path(&format!("out-{name}"));
    let mut args = vec!["solve", input.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let output = kestrel(&args);
    assert!(output.status.success(), "kestrel {args:?} failed: {}", stderr(&output));
    (output, read_json(&out))
}

#[test]
fn solve_writes_the_converged_solution() {
    let scratch = Scratch::new("solve");
    for name in REFERENCES {
        let reference = read_json(&reference_path(name));
        let (output, result) = solve_to_file(&scratch, name, &[]);
        assert!(output.stdout.is_empty(), "{name}: --out given, yet stdout has {} bytes", output.stdout.len());
        assert!(stderr(&output).contains("converged"), "{name}: {}", stderr(&output));
        assert_eq!(result["status"], "converged", "{name}");
        let (xs, us) = (matrix(&result, "X"), matrix(&result, "U"));
        assert_shape(&xs, 21, NX, "X");
        assert_shape(&us, 20, NU, "U");
        let cost = result["cost"].as_f64().unwrap();
        let cost_ref = reference["cost"].as_f64().unwrap();
        let rel = (cost - cost_ref).abs() / cost_ref.abs();
        assert!(rel <= 1e-8, "{name}: cost {cost} vs acados {cost_ref} (rel {rel:e})");
        assert!(result["kkt_residual"].as_f64().unwrap() <= 1e-6, "{name}");
        assert!(result["sqp_iterations"].as_u64().unwrap() >= 1);
        assert_eq!(result["qp_engine"], "riccati", "the default engine");
        // X[0] is x0, and the trajectory is acados' to the solver tolerance.
        let x0 = vector(&reference, "x0");
        assert!(xs[0].iter().zip(&x0).all(|(a, b)| (a - b).abs() <= 1e-9), "{name}: X[0] != x0");
        assert_eq!(vector(&result, "x0"), x0);
        let dx = xs
            .iter()
            .zip(matrix(&reference, "X"))
            .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()).collect::<Vec<_>>())
            .fold(0.0, f64::max);
        assert!(dx <= 1e-4, "{name}: |X - X_acados| = {dx:e}");
    }
}

#[test]
fn solve_with_a_tight_tolerance_matches_acados_closely() {
    let scratch = Scratch::new("tight");
    let name = REFERENCES[3];
    let reference = read_json(&reference_path(name));
    let (_, result) = solve_to_file(&scratch, name, &["--tol", "1e-10", "--max-iter", "200"]);
    assert_eq!(result["status"], "converged");
    assert!(result["kkt_residual"].as_f64().unwrap() <= 1e-10);
    let dx = matrix(&result, "X")
        .iter()
        .zip(matrix(&reference, "X"))
        .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()).collect::<Vec<_>>())
        .fold(0.0, f64::max);
    assert!(dx <= 1e-6, "|X - X_acados| = {dx:e}");
}

#[test]
fn solve_without_out_prints_the_json_to_stdout() {
    let output = kestrel(&["solve", reference_path(REFERENCES[1]).to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    let result: Value = serde_json::from_slice(&output.stdout).expect("stdout is one JSON document");
    assert_eq!(result["status"], "converged");
    assert_shape(&matrix(&result, "X"), 21, NX, "X");
}

#[test]
fn rti_takes_one_step() {
    let scratch = Scratch::new("rti");
    for name in REFERENCES {
        let (_, result) = solve_to_file(&scratch, name, &["--solver", "rti"]);
        assert_eq!(result["status"], "rti_step", "{name}");
        assert_eq!(result["sqp_iterations"], 1, "{name}");
        let xs = matrix(&result, "X");
        assert_shape(&xs, 21, NX, "X");
        assert_shape(&matrix(&result, "U"), 20, NU, "U");
        let x0 = vector(&read_json(&reference_path(name)), "x0");
        assert!(xs[0].iter().zip(&x0).all(|(a, b)| (a - b).abs() <= 1e-9), "{name}: X[0] != x0");
        assert!(result["cost"].as_f64().unwrap().is_finite());
    }
}

/// The reference instance with `edit` applied to its JSON text.
fn edited(scratch: &Scratch, file: &str, edit: impl FnOnce(&mut Value)) -> PathBuf {
    let mut value = read_json(&reference_path(REFERENCES[0]));
    edit(&mut value);
    scratch.write(file, &serde_json::to_string_pretty(&value).unwrap())
}

/// `kestrel solve path --out ...` must fail, write nothing, and say `needles` on stderr.
fn assert_rejected(scratch: &Scratch, path: &Path, needles: &[&str]) {
    let out = scratch.path("must-not-exist.json");
    let output = kestrel(&["solve", path.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let message = stderr(&output);
    assert!(!output.status.success(), "{} was accepted: {message}", path.display());
    assert!(!out.exists(), "{}: an output file was written", path.display());
    assert!(!message.contains("panicked"), "{}: {message}", path.display());
    let file = path.file_name().unwrap().to_str().unwrap();
    assert!(message.contains(file), "stderr does not name the file {file}: {message}");
    // The needles must be in what is said about the file, not in its name.
    let said = message.replace(path.to_str().unwrap(), "<file>");
    for needle in needles {
        assert!(said.contains(needle), "{}: stderr {message:?} does not contain {needle:?}", path.display());
    }
}

#[test]
fn malformed_instances_fail_naming_the_field() {
    let scratch = Scratch::new("malformed");
    let x0 = |v: &mut Value| v["x0"].as_array_mut().unwrap().clone();

    let path = scratch.write("bad-json.json", "{ \"x0\": [1, 2,");
    assert_rejected(&scratch, &path, &["line 1"]);
    let truncated = std::fs::read_to_string(reference_path(REFERENCES[0])).unwrap();
    let path = scratch.write("truncated.json", &truncated[..truncated.len() / 2]);
    assert_rejected(&scratch, &path, &["EOF"]);
    let path = scratch.write("empty.json", "");
    assert_rejected(&scratch, &path, &["EOF"]);

    let path = edited(&scratch, "missing-x0.json", |v| {
        v.as_object_mut().unwrap().remove("x0");
    });
    assert_rejected(&scratch, &path, &["x0", "missing"]);
    let path = edited(&scratch, "missing-yref.json", |v| {
        v.as_object_mut().unwrap().remove("yref");
    });
    assert_rejected(&scratch, &path, &["yref", "missing"]);
    let path = edited(&scratch, "missing-yref_e.json", |v| {
        v.as_object_mut().unwrap().remove("yref_e");
    });
    assert_rejected(&scratch, &path, &["yref_e", "missing"]);

    let path = edited(&scratch, "short-x0.json", |v| {
        let mut short = x0(v);
        short.pop();
        v["x0"] = Value::from(short);
    });
    assert_rejected(&scratch, &path, &["`x0`", "12", "13"]);
    let path = edited(&scratch, "long-x0.json", |v| {
        let mut long = x0(v);
        long.push(Value::from(0.0));
        v["x0"] = Value::from(long);
    });
    assert_rejected(&scratch, &path, &["`x0`", "14", "13"]);
    let path = edited(&scratch, "tiny-x0.json", |v| v["x0"] = Value::from(vec![0.0, 1.0]));
    assert_rejected(&scratch, &path, &["`x0`", "2"]);

    let path = edited(&scratch, "short-yref.json", |v| {
        v["yref"][3].as_array_mut().unwrap().pop();
    });
    assert_rejected(&scratch, &path, &["`yref`", "stage 3", "16", "17"]);
    let path = edited(&scratch, "short-yref_e.json", |v| {
        v["yref_e"].as_array_mut().unwrap().pop();
    });
    assert_rejected(&scratch, &path, &["`yref_e`", "6", "7"]);
    let path = edited(&scratch, "empty-yref.json", |v| v["yref"] = Value::from(Vec::<f64>::new()));
    assert_rejected(&scratch, &path, &["`yref`"]);
    let path = edited(&scratch, "wrong-N.json", |v| v["N"] = Value::from(19));
    assert_rejected(&scratch, &path, &["`yref`", "19"]);
    let path = edited(&scratch, "short-W_diag.json", |v| {
        v["W_diag"].as_array_mut().unwrap().pop();
    });
    assert_rejected(&scratch, &path, &["`W_diag`", "16", "17"]);
    let path = edited(&scratch, "negative-W_diag.json", |v| v["W_diag"][2] = Value::from(-1.0));
    assert_rejected(&scratch, &path, &["`W_diag`"]);
    let path = edited(&scratch, "long-W_e_diag.json", |v| v["W_e_diag"].as_array_mut().unwrap().push(Value::from(1.0)));
    assert_rejected(&scratch, &path, &["`W_e_diag`", "8", "7"]);
    let path = edited(&scratch, "short-lbu.json", |v| {
        v["lbu"].as_array_mut().unwrap().pop();
    });
    assert_rejected(&scratch, &path, &["`lbu`", "3", "4"]);
    let path = edited(&scratch, "crossed-bounds.json", |v| v["lbu"][0] = Value::from(1.0));
    assert_rejected(&scratch, &path, &["lbu/ubu", "stage 0"]);
    let path = edited(&scratch, "negative-step.json", |v| v["step"] = Value::from(-0.05));
    assert_rejected(&scratch, &path, &["`step`"]);
    let path = edited(&scratch, "zero-step.json", |v| v["step"] = Value::from(0.0));
    assert_rejected(&scratch, &path, &["`step`"]);
}

/// Replaces the second entry of `x0` by `token` in the raw text.
fn with_x0_token(scratch: &Scratch, file: &str, token: &str) -> PathBuf {
    let value = read_json(&reference_path(REFERENCES[0]));
    let mut x0: Vec<String> = value["x0"].as_array().unwrap().iter().map(Value::to_string).collect();
    x0[1] = token.to_owned();
    let mut object = value.as_object().unwrap().clone();
    object.remove("x0");
    let rest = serde_json::to_string(&object).unwrap();
    scratch.write(file, &format!("{{\"x0\": [{}], {}", x0.join(", "), &rest[1..]))
}

#[test]
fn nan_like_values_are_rejected() {
    let scratch = Scratch::new("nan");
    for (file, token) in [
        ("nan-string.json", "\"NaN\""),
        ("nan-bare.json", "NaN"),
        ("inf-string.json", "\"inf\""),
        ("infinity-bare.json", "Infinity"),
        ("overflow.json", "1e999"),
        ("null.json", "null"),
    ] {
        let path = with_x0_token(&scratch, file, token);
        assert_rejected(&scratch, &path, &["line 1"]);
    }
    let path = edited(&scratch, "x0-string.json", |v| v["x0"] = Value::from("abc"));
    assert_rejected(&scratch, &path, &["invalid type"]);
}

#[test]
fn nan_like_values_are_rejected_naming_the_field() {
    let scratch = Scratch::new("nan-field");
    for (file, token) in [("nan-string.json", "\"NaN\""), ("nan-bare.json", "NaN"), ("overflow.json", "1e999")] {
        let path = with_x0_token(&scratch, file, token);
        assert_rejected(&scratch, &path, &["x0"]);
    }
}

#[test]
fn a_missing_file_fails() {
    let scratch = Scratch::new("missing");
    let path = scratch.path("does-not-exist.json");
    let output = kestrel(&["solve", path.to_str().unwrap()]);
    assert!(!output.status.success());
    let message = stderr(&output);
    assert!(message.contains("does-not-exist.json") && message.contains("cannot read"), "{message}");
    assert!(output.stdout.is_empty());
    // A directory is not an instance either.
    let output = kestrel(&["solve", scratch.0.to_str().unwrap()]);
    assert!(!output.status.success());
}

#[test]
fn bad_command_line_arguments_fail() {
    let input = reference_path(REFERENCES[0]);
    let input = input.to_str().unwrap();
    for args in [
        vec!["solve", input, "--solver", "ipopt"],
        vec!["solve", input, "--tol", "nan"],
        vec!["solve", input, "--tol", "0"],
        vec!["solve"],
        vec!["solve", input, "--out", "/nonexistent-dir/kestrel/out.json"],
    ] {
        let output = kestrel(&args);
        assert!(!output.status.success(), "kestrel {args:?} succeeded");
        assert!(!stderr(&output).is_empty() && !stderr(&output).contains("panicked"), "{args:?}: {}", stderr(&output));
    }
}

#[test]
fn unknown_keys_and_bad_attitudes_in_an_instance_are_named() {
    let scratch = Scratch::new("strict");
    let path = edited(&scratch, "typo.json", |v| {
        let w = v["W_diag"].clone();
        v.as_object_mut().unwrap().insert("w_diag".into(), w);
    });
    assert_rejected(&scratch, &path, &["w_diag", "unknown field"]);
    let path = edited(&scratch, "zero-quaternion.json", |v| {
        for i in 6..10 {
            v["x0"][i] = Value::from(0.0);
        }
    });
    assert_rejected(&scratch, &path, &["quaternion", "norm 0"]);
    // Slightly off unit length: normalised, with a warning, and solved.
    let path = edited(&scratch, "nearly-unit.json", |v| {
        let qw = v["x0"][6].as_f64().unwrap();
        v["x0"][6] = Value::from(qw * 1.0004);
    });
    let out = kestrel(&["solve", path.to_str().unwrap(), "--out", scratch.path("nearly.json").to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("normalised"), "{}", stderr(&out));
}

#[cfg(unix)]
#[test]
fn an_endless_input_file_is_refused_without_reading_it_all() {
    let out = kestrel(&["solve", "/dev/zero"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("larger than"), "{}", stderr(&out));
}

#[test]
fn a_run_never_writes_outside_its_folder_nor_mixes_with_an_earlier_one() {
    let scratch = Scratch::new("outputs");
    let scenario = scratch.write("evil.toml", "name = \"../../escaped\"\ntrajectory = \"line\"\nduration = 0.05\n");
    let out_dir = scratch.path("out");
    let args = |extra: &[&str]| {
        let mut a = vec!["track", scenario.to_str().unwrap(), "--no-plots", "--out"];
        a.push(out_dir.to_str().unwrap());
        a.extend_from_slice(extra);
        a.iter().map(|s| (*s).to_owned()).collect::<Vec<String>>()
    };
    let run = |extra: &[&str]| {
        let a = args(extra);
        kestrel(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let first = run(&[]);
    assert!(first.status.success(), "{}", stderr(&first));
    assert!(out_dir.join("log.csv").is_file());
    assert!(!scratch.path("escaped").exists() && !scratch.0.parent().unwrap().join("escaped").exists());
    // A second run into the same folder is refused, and writes nothing.
    std::fs::write(out_dir.join("old.png"), b"not a plot").unwrap();
    let second = run(&[]);
    assert!(!second.status.success());
    assert!(stderr(&second).contains("--force"), "{}", stderr(&second));
    // With --force the earlier run's files go; nothing of it is left to mix.
    let forced = run(&["--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(!out_dir.join("old.png").exists());
    assert!(out_dir.join("log.csv").is_file() && out_dir.join("summary.json").is_file());
    // A JSON path that cannot be written fails before the flight.
    let blocked = scratch.write("file", "");
    let json = blocked.join("summary.json");
    let out = run(&["--force", "--json", json.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("not a folder"), "{}", stderr(&out));
}

#[test]
fn a_run_with_plots_leaves_only_its_files() {
    let scratch = Scratch::new("plots");
    let scenario = scratch.write("short.toml", "trajectory = \"line\"\nduration = 0.05\n");
    let out_dir = scratch.path("out");
    let out = kestrel(&["track", scenario.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let mut names: Vec<String> =
        std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    // No temporary file (`.partial`) of the CSV, the JSON or a plot is left.
    let want = [
        "attitude.png",
        "inputs.png",
        "log.csv",
        "path.png",
        "position.png",
        "rates.png",
        "solve_time.png",
        "summary.json",
        "velocity.png",
    ];
    assert_eq!(names, want);
}

/// `--stage-steps` of `track` and `wind-sweep`: a bad grid names the flag
/// and the part; a grid longer than the OCP allows is refused.
#[test]
fn bad_grids_on_the_command_line_name_the_flag() {
    let scratch = Scratch::new("grids");
    let out_dir = scratch.path("out");
    let out_dir = out_dir.to_str().unwrap();
    for (grid, needle) in [
        ("2x0.01,20x", "`20x` is not an interval length"),
        ("0.01,-0.05", "`-0.05` is not an interval length"),
        ("0x0.01", "`0x0.01`"),
        ("20000x0.01", "more than 10000 intervals"),
    ] {
        for command in [&["track", "line"][..], &["wind-sweep"]] {
            let out = kestrel(&[command, &["--stage-steps", grid, "--no-plots", "--out", out_dir]].concat());
            let err = stderr(&out);
            assert!(!out.status.success() && !err.contains("panicked"), "{command:?} {grid}: {err}");
            assert!(err.contains("--stage-steps") && err.contains(needle), "{command:?} {grid}: {err}");
        }
    }
    for (lambda, needle) in [("-1", ">= 0"), ("nan", ">= 0"), ("one", "invalid float")] {
        for command in [&["track", "line"][..], &["wind-sweep"]] {
            let flag = format!("--levenberg-marquardt={lambda}");
            let out = kestrel(&[command, &[flag.as_str(), "--no-plots", "--out", out_dir]].concat());
            let err = stderr(&out);
            assert!(!out.status.success() && !err.contains("panicked"), "{command:?} {lambda}: {err}");
            assert!(err.contains("--levenberg-marquardt") && err.contains(needle), "{command:?} {lambda}: {err}");
        }
    }
    for (gate, needle) in [("0", "positive threshold"), ("inf", "positive threshold"), ("wide", "not a number")] {
        for command in [&["track", "line"][..], &["wind-sweep"], &["sweep", "line", "--runs", "1"]] {
            let flag = format!("--estimator-gate={gate}");
            let out = kestrel(&[command, &[flag.as_str(), "--no-plots", "--out", out_dir]].concat());
            let err = stderr(&out);
            assert!(!out.status.success() && !err.contains("panicked"), "{command:?} {gate}: {err}");
            assert!(err.contains("--estimator-gate") && err.contains(needle), "{command:?} {gate}: {err}");
        }
    }
}

/// A scenario file's `tilt_max_deg` needs the constrained OCP, and with it
/// the run flies.
#[test]
fn a_scenario_tilt_limit_needs_the_constrained_ocp() {
    let scratch = Scratch::new("tilt");
    let nominal = scratch.write("nominal.toml", "trajectory = \"line\"\nduration = 0.1\ntilt_max_deg = 70.0\n");
    let out_dir = scratch.path("out-nominal");
    let out = kestrel(&["track", nominal.to_str().unwrap(), "--no-plots", "--out", out_dir.to_str().unwrap()]);
    let err = stderr(&out);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("tilt_max_deg") && err.contains("constrained OCP"), "{err}");
    let constrained = scratch.write(
        "constrained.toml",
        "trajectory = \"line\"\nduration = 0.1\nocp = \"constrained\"\ntilt_max_deg = 70.0\n",
    );
    let out_dir = scratch.path("out-constrained");
    let out = kestrel(&["track", constrained.to_str().unwrap(), "--no-plots", "--out", out_dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn degenerate_and_oversized_runs_are_errors() {
    let scratch = Scratch::new("durations");
    for (duration, needle) in [("1e300", "more than the limit"), ("0.001", "shorter than one control period")] {
        let scenario = scratch.write("run.toml", &format!("trajectory = \"line\"\nduration = {duration}\n"));
        let out_dir = scratch.path(&format!("out-{duration}"));
        let out = kestrel(&["track", scenario.to_str().unwrap(), "--no-plots", "--out", out_dir.to_str().unwrap()]);
        assert!(!out.status.success(), "{duration}");
        assert!(stderr(&out).contains(needle), "{duration}: {}", stderr(&out));
    }
}

#[test]
fn the_default_output_folder_never_refuses_and_never_mixes() {
    let scratch = Scratch::new("default-out");
    let scenario = scratch.write("short.toml", "trajectory = \"line\"\nduration = 0.05\n");
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_kestrel"))
            .args(["track", scenario.to_str().unwrap(), "--no-plots"])
            .current_dir(&scratch.0)
            .output()
            .unwrap()
    };
    for _ in 0..2 {
        let out = run();
        assert!(out.status.success(), "{}", stderr(&out));
    }
    assert!(scratch.path("out/line-rti-rk4/log.csv").is_file());
    assert!(scratch.path("out/line-rti-rk4-2/log.csv").is_file(), "the second run gets the next free folder");
}

#[test]
fn solve_the_constrained_variant() {
    let scratch = Scratch::new("solve-constrained");
    let name = "circle_t0.50_saturated.json";
    let (_, nominal) = solve_to_file(&scratch, name, &[]);
    let (output, constrained) = solve_to_file(&scratch, name, &["--ocp", "constrained"]);
    assert_eq!(constrained["status"], "converged", "{}", stderr(&output));
    assert_eq!((nominal["ocp"].as_str(), constrained["ocp"].as_str()), (Some("nominal"), Some("constrained")));
    assert!(stderr(&output).contains("constrained OCP"), "{}", stderr(&output));
    // The exact rotor limits are tighter than the rotor box: the cost rises.
    let (c, n) = (constrained["cost"].as_f64().unwrap(), nominal["cost"].as_f64().unwrap());
    assert!(c > n, "constrained cost {c} <= nominal {n}");
    assert!(constrained["largest_soft_violation"].as_f64().unwrap() >= 0.0);
    // A solve output reads back as an instance.
    let again = scratch.path("again.json");
    std::fs::write(&again, serde_json::to_string(&constrained).unwrap()).unwrap();
    let output = kestrel(&["solve", again.to_str().unwrap(), "--ocp", "constrained"]);
    assert!(output.status.success(), "{}", stderr(&output));
}

#[test]
fn track_flies_the_constrained_variant() {
    let scratch = Scratch::new("track-constrained");
    let scenario = scratch.write("short.toml", "trajectory = \"line\"\nduration = 0.5\n");
    let (out_dir, json) = (scratch.path("out"), scratch.path("run.json"));
    let args =
        ["track", scenario.to_str().unwrap(), "--ocp", "constrained", "--no-plots", "--out", out_dir.to_str().unwrap()];
    let output = kestrel(&[&args[..], &["--json", json.to_str().unwrap()]].concat());
    assert!(output.status.success(), "{}", stderr(&output));
    let summary = read_json(&json);
    let run = if summary.is_array() { summary[0].clone() } else { summary };
    assert_eq!(run["status"], "completed", "{run}");
    assert_eq!(run["failed_steps"], 0, "{run}");
    assert!(out_dir.join("log.csv").is_file());
    // The report counts the constrained rows' activity; the steady line
    // keeps every row inside its bounds.
    let constraints = &run["constraints"];
    for key in ["rotor_active_steps", "tilt_active_steps", "floor_active_steps", "soft_violated_steps"] {
        assert!(constraints[key].as_u64().is_some_and(|n| n <= 50), "{key}: {constraints}");
    }
    assert_eq!(constraints["soft_violated_steps"], 0, "{constraints}");
    let printed = String::from_utf8_lossy(&output.stdout);
    assert!(printed.contains("Constrained OCP: steps whose plan"), "{printed}");
}

#[test]
fn track_counts_the_active_constraints_where_the_reference_is_infeasible() {
    let scratch = Scratch::new("track-constrained-infeasible");
    let scenario = scratch.write("short.toml", "trajectory = \"infeasible\"\nduration = 2.0\n");
    let json = scratch.path("run.json");
    let args =
        ["track", scenario.to_str().unwrap(), "--ocp", "constrained", "--no-plots", "--json", json.to_str().unwrap()];
    let output = kestrel(&[&args[..], &["--out", scratch.path("out").to_str().unwrap()]].concat());
    assert!(output.status.success(), "{}", stderr(&output));
    let summary = read_json(&json);
    let run = if summary.is_array() { summary[0].clone() } else { summary };
    let constraints = &run["constraints"];
    // The fast circle needs more than the rotors and the tilt limit allow.
    assert!(constraints["rotor_active_steps"].as_u64().unwrap() > 0, "{constraints}");
    assert!(constraints["tilt_active_steps"].as_u64().unwrap() > 0, "{constraints}");
    assert!(constraints["largest_soft_violation"].as_f64().unwrap() > 0.0, "{constraints}");
    // A nominal run reports no constrained rows.
    let (nominal_json, out) = (scratch.path("nominal.json"), scratch.path("out-nominal"));
    let args = ["track", scenario.to_str().unwrap(), "--no-plots", "--json", nominal_json.to_str().unwrap()];
    assert!(kestrel(&[&args[..], &["--out", out.to_str().unwrap()]].concat()).status.success());
    let nominal = read_json(&nominal_json);
    let nominal = if nominal.is_array() { nominal[0].clone() } else { nominal };
    assert!(nominal.get("constraints").is_none(), "{nominal}");
}

#[test]
fn solve_with_the_exact_hessian_needs_fewer_iterations_for_the_same_solution() {
    let scratch = Scratch::new("exact");
    let name = "circle_t0.50_saturated.json";
    let tight = ["--tol", "1e-10", "--max-iter", "200"];
    let (_, gauss_newton) = solve_to_file(&scratch, name, &[&tight[..], &["--hessian", "gauss-newton"]].concat());
    let (_, adaptive) = solve_to_file(&scratch, name, &tight);
    assert_eq!(adaptive["hessian"], "adaptive", "the default");
    let (_, exact) = solve_to_file(&scratch, name, &[&tight[..], &["--hessian", "exact"]].concat());
    assert_eq!((&gauss_newton["hessian"], &exact["hessian"]), (&Value::from("gauss-newton"), &Value::from("exact")));
    assert_eq!(exact["status"], "converged");
    assert_eq!(adaptive["status"], "converged");
    let iterations = |v: &Value| v["sqp_iterations"].as_u64().unwrap();
    assert!(iterations(&adaptive) * 4 <= iterations(&gauss_newton), "adaptive {}", iterations(&adaptive));
    assert!(
        iterations(&exact) * 4 <= iterations(&gauss_newton),
        "{} vs {}",
        iterations(&exact),
        iterations(&gauss_newton)
    );
    let dx = matrix(&exact, "X")
        .iter()
        .zip(matrix(&gauss_newton, "X"))
        .flat_map(|(a, b)| a.iter().zip(b).map(|(a, b)| (a - b).abs()).collect::<Vec<_>>())
        .fold(0.0, f64::max);
    assert!(dx <= 1e-8, "exact vs Gauss-Newton: |dX| = {dx:e}");
}

#[test]
fn solve_that_stops_short_says_so() {
    let scratch = Scratch::new("short");
    let name = "circle_t0.50_saturated.json";
    let (output, result) = solve_to_file(&scratch, name, &["--max-iter", "3", "--hessian", "gauss-newton"]);
    assert_eq!(result["status"], "max_iterations");
    assert!(stderr(&output).contains("NOT CONVERGED (max_iterations)"), "{}", stderr(&output));
    let (output, result) = solve_to_file(&scratch, name, &["--tol", "1e-10", "--max-iter", "200"]);
    assert_eq!(result["status"], "converged");
    assert!(!stderr(&output).contains("NOT CONVERGED"), "{}", stderr(&output));
    assert!(stderr(&output).contains("the exact Hessian took over"), "{}", stderr(&output));
}
