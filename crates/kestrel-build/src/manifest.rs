//! The manifest that `kestrel-codegen` writes beside each model's C file.
//!
//! Parsed with serde into these types, unknown fields rejected, so that a
//! manifest from another codegen version fails loudly instead of being read
//! half-right. The `schema` field names the format version.

use serde::Deserialize;

/// The manifest format this crate reads.
pub const SCHEMA: &str = "kestrel-model/1";
/// The C integer type the runtime declares (`CasadiInt = i64`).
pub const CASADI_INT: &str = "long long int";
/// The C real type the runtime declares.
pub const CASADI_REAL: &str = "double";
/// The kernels every model provides, in the order of `kestrel::model::KernelDefs`.
pub const KERNEL_KINDS: [&str; 4] = ["ode", "ode_jac", "rk4", "rk4_sens"];
/// The kernel of a model with path constraints: `(x, u, p) -> (h, dh/dx, dh/du)`.
pub const CONSTRAINT_KIND: &str = "h_jac";

/// One `generated/<model>/manifest.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Format version, [`SCHEMA`].
    pub schema: String,
    /// Model name: the folder, the Rust module and the prefix of every C symbol.
    pub name: String,
    /// One line for the generated Rust docs.
    pub doc: String,
    /// Number of states.
    pub nx: usize,
    /// Number of inputs.
    pub nu: usize,
    /// Number of parameters.
    pub np: usize,
    /// State names, in order.
    pub states: Vec<String>,
    /// Input names, in order.
    pub inputs: Vec<String>,
    /// Parameters with their defaults, in order.
    pub parameters: Vec<Parameter>,
    /// Path-constraint rows, in order (none for a model without them).
    #[serde(default)]
    pub constraints: Vec<Constraint>,
    /// The CasADi functions in the C file.
    pub functions: Vec<Function>,
    /// CasADi version that generated the C.
    pub casadi_version: String,
    /// CasADi code-generator options.
    pub codegen_options: CodegenOptions,
    /// CasADi function options.
    pub function_options: FunctionOptions,
    /// sha256 over the sources that produced the model.
    pub source_sha256: String,
}

/// A model parameter.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Parameter {
    /// Name.
    pub name: String,
    /// Default value (finite).
    pub default: f64,
}

/// One named path-constraint row `lower <= h(x, u, p) <= upper`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Constraint {
    /// Name.
    pub name: String,
    /// Default lower bound; `None` for none.
    pub lower: Option<f64>,
    /// Default upper bound; `None` for none.
    pub upper: Option<f64>,
    /// Whether the row also holds at the terminal state (then independent of u).
    pub terminal: bool,
}

/// One generated CasADi function.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Function {
    /// Which kernel: one of [`KERNEL_KINDS`].
    pub kind: String,
    /// C symbol.
    pub symbol: String,
    /// Input ports.
    pub inputs: Vec<Port>,
    /// Output ports.
    pub outputs: Vec<Port>,
}

/// A dense input or output of a CasADi function.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Port {
    /// Port name.
    pub name: String,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
}

/// The ABI-relevant CasADi code-generator options.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CodegenOptions {
    /// Whether a header was written.
    pub with_header: bool,
    /// C type of `casadi_int`.
    pub casadi_int: String,
    /// C type of `casadi_real`.
    pub casadi_real: String,
}

/// CasADi function options.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FunctionOptions {
    /// Common-subexpression elimination.
    pub cse: bool,
}

/// Rust keywords: a model name becomes a module and a type, so none may be one.
const RUST_KEYWORDS: [&str; 51] = [
    "as", "async", "await", "break", "const", "continue", "crate", "dyn", "else", "enum", "extern", "false", "fn",
    "for", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return", "self", "static",
    "struct", "super", "trait", "true", "type", "unsafe", "use", "where", "while", "abstract", "become", "box", "do",
    "final", "macro", "override", "priv", "typeof", "unsized", "virtual", "yield", "try", "gen",
];

/// Whether `name` is a lower-case identifier usable as a Rust module and C prefix.
fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
}

impl Manifest {
    /// Parses a manifest from its JSON text.
    ///
    /// # Errors
    /// The serde error, located by line and column, as text.
    pub fn from_json(text: &str) -> Result<Self, String> {
        serde_json::from_str(text).map_err(|e| e.to_string())
    }

    /// Checks everything the generated bindings rely on: the schema, the
    /// ABI, the names, the dimensions and the kernels with their port sizes.
    ///
    /// # Errors
    /// A message naming the first problem.
    pub fn validate(&self) -> Result<(), String> {
        if self.schema != SCHEMA {
            return Err(format!(
                "schema `{}`, this kestrel-build reads `{SCHEMA}`; regenerate with a matching kestrel-codegen",
                self.schema
            ));
        }
        if !is_identifier(&self.name) || RUST_KEYWORDS.contains(&self.name.as_str()) {
            return Err(format!(
                "model name `{}` is not a lower-case identifier that is not a Rust keyword",
                self.name
            ));
        }
        let (int, real) = (&self.codegen_options.casadi_int, &self.codegen_options.casadi_real);
        if int != CASADI_INT || real != CASADI_REAL {
            return Err(format!(
                "generated with casadi_int `{int}` and casadi_real `{real}`; the runtime needs `{CASADI_INT}` and `{CASADI_REAL}`"
            ));
        }
        let lists = [
            ("nx", "states", self.nx, self.states.iter().collect::<Vec<_>>()),
            ("nu", "inputs", self.nu, self.inputs.iter().collect()),
            ("np", "parameters", self.np, self.parameters.iter().map(|p| &p.name).collect()),
        ];
        for (key, what, count, names) in &lists {
            if *count != names.len() {
                return Err(format!("`{key}` is {count} but {} {what} are listed", names.len()));
            }
            for (i, name) in names.iter().enumerate() {
                if !is_identifier(name) {
                    return Err(format!("{what}: `{name}` is not a lower-case identifier"));
                }
                if names[..i].contains(name) {
                    return Err(format!("{what}: `{name}` is listed twice"));
                }
            }
        }
        if self.nx == 0 || self.nu == 0 {
            return Err("a model needs at least one state and one input".into());
        }
        if let Some(p) = self.parameters.iter().find(|p| !p.default.is_finite()) {
            return Err(format!("parameter `{}` has the non-finite default {}", p.name, p.default));
        }
        let (nx, nu, np) = (self.nx, self.nu, self.np);
        let (Some(nx_nx), Some(nx_nu)) = (nx.checked_mul(nx), nx.checked_mul(nu)) else {
            return Err(format!("{nx} states and {nu} inputs: the Jacobians have more entries than can be counted"));
        };
        let nh = self.constraints.len();
        let (Some(nh_nx), Some(nh_nu)) = (nh.checked_mul(nx), nh.checked_mul(nu)) else {
            return Err(format!("{nh} constraint rows: the Jacobians have more entries than can be counted"));
        };
        for (i, c) in self.constraints.iter().enumerate() {
            if !is_identifier(&c.name) {
                return Err(format!("constraints: `{}` is not a lower-case identifier", c.name));
            }
            if self.constraints[..i].iter().any(|d| d.name == c.name) {
                return Err(format!("constraints: `{}` is listed twice", c.name));
            }
            let (lower, upper) = (c.lower.unwrap_or(f64::NEG_INFINITY), c.upper.unwrap_or(f64::INFINITY));
            if lower.is_nan() || upper.is_nan() || lower > upper || lower == f64::INFINITY || upper == f64::NEG_INFINITY
            {
                return Err(format!("constraint `{}` has the bounds {lower}..{upper}", c.name));
            }
        }
        let mut expected: Vec<(&str, Vec<usize>, Vec<usize>)> = vec![
            ("ode", vec![nx, nu, np], vec![nx]),
            ("ode_jac", vec![nx, nu, np], vec![nx, nx_nx, nx_nu]),
            ("rk4", vec![nx, nu, np, 1], vec![nx]),
            ("rk4_sens", vec![nx, nu, np, 1], vec![nx, nx_nx, nx_nu]),
        ];
        if nh > 0 {
            expected.push((CONSTRAINT_KIND, vec![nx, nu, np], vec![nh, nh_nx, nh_nu]));
        }
        for (kind, ins, outs) in expected {
            let mut matching = self.functions.iter().filter(|f| f.kind == kind);
            let (Some(f), None) = (matching.next(), matching.next()) else {
                return Err(format!("needs exactly one `{kind}` function"));
            };
            if f.symbol != format!("{}_{kind}", self.name) {
                return Err(format!("function `{kind}` has symbol `{}`, expected `{}_{kind}`", f.symbol, self.name));
            }
            if let Some(p) = f.inputs.iter().chain(&f.outputs).find(|p| p.rows.checked_mul(p.cols).is_none()) {
                return Err(format!(
                    "`{}`: port `{}` is {}x{}, more entries than can be counted",
                    f.symbol, p.name, p.rows, p.cols
                ));
            }
            // No overflow: checked just above.
            let sizes = |ports: &[Port]| ports.iter().map(|p| p.rows * p.cols).collect::<Vec<_>>();
            if sizes(&f.inputs) != ins || sizes(&f.outputs) != outs {
                return Err(format!(
                    "`{}` has port sizes {:?} -> {:?}, the model's dimensions need {ins:?} -> {outs:?}",
                    f.symbol,
                    sizes(&f.inputs),
                    sizes(&f.outputs)
                ));
            }
            if let Some(port) = f.inputs.iter().chain(&f.outputs).find(|p| !is_identifier(&p.name)) {
                return Err(format!("`{}`: port name `{}` is not a lower-case identifier", f.symbol, port.name));
            }
        }
        let known = |kind: &str| KERNEL_KINDS.contains(&kind) || (nh > 0 && kind == CONSTRAINT_KIND);
        if let Some(f) = self.functions.iter().find(|f| !known(&f.kind)) {
            return Err(format!(
                "unknown function kind `{}`; this kestrel-build knows {KERNEL_KINDS:?} and `{CONSTRAINT_KIND}` with constraints",
                f.kind
            ));
        }
        Ok(())
    }

    /// The Rust type name: `kinematic_car` becomes `KinematicCar`.
    #[must_use]
    pub fn type_name(&self) -> String {
        self.name
            .split('_')
            .map(|part| {
                let mut chars = part.chars();
                chars.next().map(|c| c.to_ascii_uppercase().to_string() + chars.as_str()).unwrap_or_default()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cartpole() -> Manifest {
        let text = include_str!("../tests/data/cartpole_manifest.json");
        Manifest::from_json(text).expect("the test manifest parses")
    }

    #[test]
    fn a_generated_manifest_is_valid() {
        let m = cartpole();
        m.validate().unwrap();
        assert_eq!(m.type_name(), "Cartpole");
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let text = include_str!("../tests/data/cartpole_manifest.json").replacen("\"doc\"", "\"docs\"", 1);
        let err = Manifest::from_json(&text).unwrap_err();
        assert!(err.contains("docs"), "{err}");
    }

    #[test]
    fn inconsistent_manifests_are_rejected() {
        type Edit = fn(&mut Manifest);
        let cases: [(&str, Edit); 8] = [
            ("schema", |m| m.schema = "kestrel-model/0".into()),
            ("Rust keyword", |m| m.name = "loop".into()),
            ("casadi_int", |m| m.codegen_options.casadi_int = "int".into()),
            ("`nx` is", |m| m.nx += 1),
            ("listed twice", |m| m.states[1] = m.states[0].clone()),
            ("exactly one `rk4`", |m| m.functions.retain(|f| f.kind != "rk4")),
            ("non-finite", |m| m.parameters[0].default = f64::NAN),
            // A size beyond usize is an error, not an overflow.
            ("more entries than can be counted", |m| {
                m.functions[0].inputs[0].rows = usize::MAX;
                m.functions[0].inputs[0].cols = 2;
            }),
        ];
        for (needle, break_it) in cases {
            let mut m = cartpole();
            break_it(&mut m);
            let err = m.validate().unwrap_err();
            assert!(err.contains(needle), "expected `{needle}` in `{err}`");
        }
    }
}
