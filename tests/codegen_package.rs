//! The Python package's CasADi pin is stated twice (the pip dependency and
//! `kestrel_codegen.CASADI_VERSION`, which the generate command checks);
//! they must agree, and every committed manifest must carry that version.

use std::path::Path;

fn read(path: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The text between `prefix` and the next `"` on the first line containing `prefix`.
fn quoted_after(text: &str, prefix: &str) -> String {
    let start = text.find(prefix).unwrap_or_else(|| panic!("`{prefix}` not found")) + prefix.len();
    text[start..start + text[start..].find('"').expect("closing quote")].to_owned()
}

#[test]
fn the_casadi_pin_is_the_same_everywhere() {
    let pyproject = quoted_after(&read("codegen/pyproject.toml"), "\"casadi==");
    let package = quoted_after(&read("codegen/kestrel_codegen/__init__.py"), "CASADI_VERSION = \"");
    assert_eq!(pyproject, package, "codegen/pyproject.toml and kestrel_codegen.CASADI_VERSION disagree");
    for manifest in [
        "generated/quadrotor/manifest.json",
        "generated/cartpole/manifest.json",
        "generated/quadrotor_lag/manifest.json",
        "templates/car/generated/car/manifest.json",
    ] {
        let version = quoted_after(&read(manifest), "\"casadi_version\": \"");
        assert_eq!(version, package, "{manifest} was generated with CasADi {version}");
    }
}

/// The quadrotor's rotor rows are linear in u (constant `c`, `d`, no kernel
/// rows), the tilt row is not (it is the constraint kernel's only row).
#[test]
fn linear_rows_become_constant_coefficients_and_nonlinear_ones_a_kernel() {
    let json: serde_json::Value = serde_json::from_str(&read("generated/quadrotor/manifest.json")).unwrap();
    let rows = json["constraints"].as_array().unwrap();
    let linear: Vec<&str> = rows.iter().filter(|r| !r["d"].is_null()).map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(linear, ["rotor1", "rotor2", "rotor3", "rotor4"]);
    let tilt = rows.iter().find(|r| r["name"] == "tilt").unwrap();
    assert!(tilt["c"].is_null() && tilt["d"].is_null());
    let h_jac = json["functions"].as_array().unwrap().iter().find(|f| f["kind"] == "h_jac").unwrap();
    assert_eq!(h_jac["outputs"][0]["rows"], 1, "only the tilt row has a kernel");
}

/// The declaration checks of `kestrel_codegen` (Python), run with the
/// interpreter CI sets in `KESTREL_PYTHON` on the source tree's package.
#[test]
fn the_codegen_package_detects_linear_rows_and_rejects_bad_declarations() {
    let Some(python) = std::env::var_os("KESTREL_PYTHON") else {
        eprintln!("KESTREL_PYTHON is not set: the Python declaration checks did not run");
        return;
    };
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(DECLARATION_CHECKS)
        .env("PYTHONPATH", Path::new(env!("CARGO_MANIFEST_DIR")).join("codegen"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("KESTREL_PYTHON runs");
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("declaration checks: ok"), "{text}");
}

const DECLARATION_CHECKS: &str = r#"
import casadi as ca
from kestrel_codegen import Model, Soft
from kestrel_codegen.emit import kernels, linear_rows

def model():
    m = Model("t", states=["a", "b"], inputs=["c"], parameters={"k": 1.0})
    m.dynamics(lambda x, u, p: [x.b, u.c])
    return m

m = model()
m.constraint("lin", lower=0.0, upper=1.0)(lambda x, u, p: x.a - 2 * u.c)
m.constraint("quad", lower=0.0)(lambda x, u, p: x.a * x.b)
m.constraint("param", lower=0.0)(lambda x, u, p: p.k * x.a)
m.constraint("offset", lower=0.0)(lambda x, u, p: x.a + 1)
m.constraint("end", lower=0.0, terminal=True)(lambda x, u, p: x.b)
m.constraint("soft", lower=0.0, upper=2.0, soft=Soft(l1=3.0, l2=4.0, l2_upper=5.0))(lambda x, u, p: ca.sin(x.a))
assert linear_rows(m) == {"lin": ([1.0, 0.0], [-2.0])}, linear_rows(m)
assert [c.initial for c in m.constraints] == [True, False, False, False, False, False]
soft = m.constraints[-1].soft
assert soft == {"l1_lower": 3.0, "l1_upper": 3.0, "l2_lower": 4.0, "l2_upper": 5.0}, soft
h_jac = [f for f in kernels(m) if f.name() == "t_h_jac"][0]
assert h_jac.size1_out(0) == 5, "every row but the linear one has a kernel row"

def rejects(fn, *needles):
    try:
        fn()
    except ValueError as e:
        assert all(n in str(e) for n in needles), (str(e), needles)
    else:
        raise AssertionError(f"accepted: {needles}")

rejects(lambda: m.constraint("r1", lower=1.0, upper=0.0), "'r1'", "lower bound 1.0 > upper bound 0.0")
rejects(lambda: m.constraint("r2", lower=0.0, soft=Soft(l1=-1.0)), "'r2'", "l1_lower")
rejects(lambda: m.constraint("r3", lower=0.0, soft=Soft(l2=float("nan"))), "'r3'", "l2_lower")
rejects(lambda: m.constraint("r4", lower=0.0, soft=Soft(l1_upper=1.0)), "'r4'", "without a bound")
rejects(lambda: m.constraint("r5", upper=float("inf")), "'r5'", "finite")
rejects(lambda: m.constraint("lin", lower=0.0), "'lin'", "already declared")
rejects(lambda: m.state_bound("z", lower=0.0), "no state named 'z'")
rejects(lambda: m.state_bound("a", lower=1.0, upper=0.0), "'a'", "lower bound")
rejects(lambda: m.input_bound("c"), "'c'", "lower or an upper")
m.state_bound("a", lower=0.0, soft=Soft(l1=1.0))
rejects(lambda: m.state_bound("a", upper=1.0), "'a'", "already declared")

n = model()
cost = n.least_squares("track", stage=lambda x, u, p: [x.a, x.a * x.b, u.c], terminal=lambda x, p: [x.b])
assert cost.outputs == ["a", "y1", "c"] and cost.outputs_e == ["b"], (cost.outputs, cost.outputs_e)
named = n.least_squares("named", stage=lambda x, u, p: [x.a, u.c], names=["pos", "push"])
assert named.outputs == ["pos", "push"]
rejects(lambda: n.least_squares("bad", stage=lambda x, u, p: [x.a, u.c], names=["one"]), "'bad'", "1 stage output names")
print("declaration checks: ok")
"#;
