//! The manifest that `kestrel-codegen` writes beside each model's C file.
//!
//! Parsed with serde into these types, unknown fields rejected, so that a
//! manifest from another codegen version fails loudly instead of being read
//! half-right. The `schema` field names the format version.

use serde::Deserialize;

/// The manifest format this crate reads.
pub const SCHEMA: &str = "kestrel-model/2";
/// The C integer type the runtime declares (`CasadiInt = i64`).
pub const CASADI_INT: &str = "long long int";
/// The C real type the runtime declares.
pub const CASADI_REAL: &str = "double";
/// The kernels every model provides, in the order of `kestrel::model::KernelDefs`.
pub const KERNEL_KINDS: [&str; 4] = ["ode", "ode_jac", "rk4", "rk4_sens"];
/// The kernel of a model with path constraints: `(x, u, p) -> (h, dh/dx, dh/du)`.
pub const CONSTRAINT_KIND: &str = "h_jac";
/// The Hessian of `lamᵀ F` of the RK4 step in `(x, u)`: `(x, u, p, h, lam) -> hess`.
pub const DYNAMICS_HESSIAN_KIND: &str = "rk4_hess";
/// The Hessian of `muᵀ h` in `(x, u)`: `(x, u, p, mu) -> hess`.
pub const CONSTRAINT_HESSIAN_KIND: &str = "h_hess";
/// The parameter sensitivity of the RK4 step: `(x, u, p, h) -> (x+, dx+/dp)`.
pub const PARAMETER_SENSITIVITY_KIND: &str = "rk4_psens";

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
    /// Path-constraint rows, in declaration order (none for a model
    /// without them): linear rows (with `c`, `d`) and kernel rows.
    #[serde(default)]
    pub constraints: Vec<Constraint>,
    /// Bounds on states by name.
    #[serde(default)]
    pub state_bounds: Vec<Bound>,
    /// Bounds on inputs by name.
    #[serde(default)]
    pub input_bounds: Vec<Bound>,
    /// Declared costs, in order (none for a model without them).
    #[serde(default)]
    pub costs: Vec<Cost>,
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
    /// Whether the row also holds at stage 0.
    pub initial: bool,
    /// Default penalties of a soft row; `None` for a hard row.
    pub soft: Option<Penalty>,
    /// `C` (`nx` entries) of a row linear in `(x, u)`, emitted without a kernel.
    pub c: Option<Vec<f64>>,
    /// `D` (`nu` entries) of a linear row.
    pub d: Option<Vec<f64>>,
}

impl Constraint {
    /// Whether the row is linear (constant `c`, `d`, no kernel).
    #[must_use]
    pub fn is_linear(&self) -> bool {
        self.c.is_some()
    }
}

/// A bound `lower <= v <= upper` on the state or input called `name`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bound {
    /// The state's or input's name (also the row's name).
    pub name: String,
    /// Default lower bound; `None` for none.
    pub lower: Option<f64>,
    /// Default upper bound; `None` for none.
    pub upper: Option<f64>,
    /// Default penalties of a soft bound; `None` for a hard one.
    pub soft: Option<Penalty>,
}

/// The default price of violating a soft row: L1 and L2 penalties per side.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Penalty {
    /// L1 penalty of the lower side.
    pub l1_lower: f64,
    /// L1 penalty of the upper side.
    pub l1_upper: f64,
    /// L2 penalty of the lower side.
    pub l2_lower: f64,
    /// L2 penalty of the upper side.
    pub l2_upper: f64,
}

/// One declared cost: a least-squares residual or a general cost.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cost {
    /// Name.
    pub name: String,
    /// `least_squares` or `general`.
    pub kind: String,
    /// Whether it has a terminal term.
    pub terminal: bool,
    /// Stage residual size (0 for a general cost).
    pub ny: usize,
    /// Terminal residual size (0 without a terminal residual).
    pub ny_e: usize,
    /// Names of the stage residual's outputs (`ny` of them).
    pub outputs: Vec<String>,
    /// Names of the terminal residual's outputs (`ny_e` of them).
    pub outputs_e: Vec<String>,
    /// `Vx` (`ny × nx`, column-major) of a residual linear in `(x, u)`.
    pub vx: Option<Vec<f64>>,
    /// `Vu` (`ny × nu`, column-major) of a residual linear in `(x, u)`.
    pub vu: Option<Vec<f64>>,
    /// `Vx_e` (`ny_e × nx`, column-major) of a linear terminal residual.
    pub vx_e: Option<Vec<f64>>,
}

impl Cost {
    /// Whether the stage residual is linear (emitted as `Vx`, `Vu`).
    #[must_use]
    pub fn is_linear(&self) -> bool {
        self.vx.is_some()
    }

    /// The C-symbol stem of this cost's kernels, after the model name.
    #[must_use]
    pub fn kind_prefix(&self) -> String {
        format!("cost_{}", self.name)
    }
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
        self.validate_rows()?;
        let nh = self.constraints.iter().filter(|c| !c.is_linear()).count();
        let (Some(nh_nx), Some(nh_nu)) = (nh.checked_mul(nx), nh.checked_mul(nu)) else {
            return Err(format!("{nh} constraint rows: the Jacobians have more entries than can be counted"));
        };
        let mut expected: Vec<(String, Vec<usize>, Vec<usize>)> = vec![
            ("ode".into(), vec![nx, nu, np], vec![nx]),
            ("ode_jac".into(), vec![nx, nu, np], vec![nx, nx_nx, nx_nu]),
            ("rk4".into(), vec![nx, nu, np, 1], vec![nx]),
            ("rk4_sens".into(), vec![nx, nu, np, 1], vec![nx, nx_nx, nx_nu]),
        ];
        let nw = nx + nu;
        let Some(nw_nw) = nw.checked_mul(nw) else {
            return Err(format!("{nx} states and {nu} inputs: the Hessians have more entries than can be counted"));
        };
        expected.push((DYNAMICS_HESSIAN_KIND.into(), vec![nx, nu, np, 1, nx], vec![nw_nw]));
        let Some(nx_np) = nx.checked_mul(np) else {
            return Err(format!("{nx} states and {np} parameters: dx+/dp has more entries than can be counted"));
        };
        expected.push((PARAMETER_SENSITIVITY_KIND.into(), vec![nx, nu, np, 1], vec![nx, nx_np]));
        if nh > 0 {
            expected.push((CONSTRAINT_KIND.into(), vec![nx, nu, np], vec![nh, nh_nx, nh_nu]));
            expected.push((CONSTRAINT_HESSIAN_KIND.into(), vec![nx, nu, np, nh], vec![nw_nw]));
        }
        for (i, c) in self.costs.iter().enumerate() {
            expected.extend(self.cost_kernels(i, c, nw_nw)?);
        }
        for (kind, ins, outs) in &expected {
            let (kind, ins, outs) = (kind.as_str(), ins.clone(), outs.clone());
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
        if let Some(f) = self.functions.iter().find(|f| !expected.iter().any(|(kind, ..)| *kind == f.kind)) {
            let known: Vec<&str> = expected.iter().map(|(kind, ..)| kind.as_str()).collect();
            return Err(format!("unknown function kind `{}`; this model's declaration needs {known:?}", f.kind));
        }
        Ok(())
    }

    /// Checks the declared rows: constraints, state and input bounds share
    /// one namespace of identifiers; bounds ordered, penalties finite and
    /// non-negative, linear rows with `nx` + `nu` finite entries.
    fn validate_rows(&self) -> Result<(), String> {
        let bounds = self.state_bounds.iter().map(|b| ("state bound", b, &self.states));
        let bounds = bounds.chain(self.input_bounds.iter().map(|b| ("input bound", b, &self.inputs)));
        let mut names: Vec<&str> = Vec::new();
        let rows = self.constraints.iter().map(|c| ("constraint", c.name.as_str(), c.lower, c.upper, c.soft.as_ref()));
        let rows =
            rows.chain(bounds.clone().map(|(kind, b, _)| (kind, b.name.as_str(), b.lower, b.upper, b.soft.as_ref())));
        for (kind, name, lower, upper, soft) in rows {
            if !is_identifier(name) {
                return Err(format!("{kind} `{name}`: not a lower-case identifier"));
            }
            if names.contains(&name) {
                return Err(format!("{kind} `{name}`: a row of that name is listed twice"));
            }
            names.push(name);
            let (lo, up) = (lower.unwrap_or(f64::NEG_INFINITY), upper.unwrap_or(f64::INFINITY));
            if lo.is_nan() || up.is_nan() || lo > up || lo == f64::INFINITY || up == f64::NEG_INFINITY {
                return Err(format!("{kind} `{name}` has the bounds {lo}..{up}"));
            }
            if let Some(p) = soft {
                let sides = [
                    ("l1_lower", p.l1_lower),
                    ("l1_upper", p.l1_upper),
                    ("l2_lower", p.l2_lower),
                    ("l2_upper", p.l2_upper),
                ];
                if let Some((side, v)) = sides.iter().find(|(_, v)| !v.is_finite() || *v < 0.0) {
                    return Err(format!("{kind} `{name}`: soft penalty {side} is {v}, expected a finite number >= 0"));
                }
            }
        }
        for (kind, b, list) in bounds {
            if !list.contains(&b.name) {
                return Err(format!("{kind} `{}`: the model has no such {}", b.name, &kind[..5]));
            }
            if b.lower.is_none() && b.upper.is_none() {
                return Err(format!("{kind} `{}` has neither a lower nor an upper bound", b.name));
            }
        }
        for c in &self.constraints {
            match (&c.c, &c.d) {
                (None, None) => {}
                (Some(cx), Some(du)) if cx.len() == self.nx && du.len() == self.nu => {
                    if cx.iter().chain(du).any(|v| !v.is_finite()) {
                        return Err(format!("constraint `{}`: a linear coefficient is not finite", c.name));
                    }
                    if c.terminal {
                        return Err(format!("constraint `{}`: a linear row cannot be terminal", c.name));
                    }
                }
                _ => {
                    return Err(format!(
                        "constraint `{}`: `c` and `d` must both be {} and {} entries or absent",
                        c.name, self.nx, self.nu
                    ));
                }
            }
        }
        Ok(())
    }

    /// Checks cost `c` (number `i`) and returns the kernels it needs, with
    /// their port sizes: none for a linear residual, the residual's Jacobian
    /// and Hessian kernels otherwise, the value-gradient-Hessian kernels of
    /// a general cost.
    #[allow(clippy::type_complexity)]
    fn cost_kernels(&self, i: usize, c: &Cost, nw_nw: usize) -> Result<Vec<(String, Vec<usize>, Vec<usize>)>, String> {
        let (nx, nu, np) = (self.nx, self.nu, self.np);
        let name = &c.name;
        if !is_identifier(name) {
            return Err(format!("costs: `{name}` is not a lower-case identifier"));
        }
        if self.costs[..i].iter().any(|d| d.name == *name) {
            return Err(format!("costs: `{name}` is listed twice"));
        }
        let stem = c.kind_prefix();
        let mut kernels = Vec::new();
        match c.kind.as_str() {
            "general" => {
                if c.ny != 0
                    || c.ny_e != 0
                    || !c.outputs.is_empty()
                    || !c.outputs_e.is_empty()
                    || c.vx.is_some()
                    || c.vu.is_some()
                    || c.vx_e.is_some()
                {
                    return Err(format!("cost `{name}`: a general cost has no residual sizes or matrices"));
                }
                kernels.push((format!("{stem}_l"), vec![nx, nu, np], vec![1, nx, nu, nw_nw]));
                if c.terminal {
                    kernels.push((format!("{stem}_l_e"), vec![nx, np], vec![1, nx, nx * nx]));
                }
            }
            "least_squares" => {
                if c.ny == 0 || c.terminal != (c.ny_e > 0) {
                    return Err(format!(
                        "cost `{name}`: residual sizes {} and {} do not fit a least-squares cost (terminal: {})",
                        c.ny, c.ny_e, c.terminal
                    ));
                }
                for (what, names, count) in [("outputs", &c.outputs, c.ny), ("outputs_e", &c.outputs_e, c.ny_e)] {
                    if names.len() != count {
                        return Err(format!("cost `{name}`: {} `{what}` for {count} residual rows", names.len()));
                    }
                    for (j, n) in names.iter().enumerate() {
                        if !is_identifier(n) || names[..j].contains(n) {
                            return Err(format!("cost `{name}`: `{what}` entry `{n}` is not a distinct identifier"));
                        }
                    }
                }
                let (Some(ny_nx), Some(ny_nu), Some(nye_nx)) =
                    (c.ny.checked_mul(nx), c.ny.checked_mul(nu), c.ny_e.checked_mul(nx))
                else {
                    return Err(format!("cost `{name}`: more residual entries than can be counted"));
                };
                match (&c.vx, &c.vu) {
                    (Some(vx), Some(vu)) if vx.len() == ny_nx && vu.len() == ny_nu => {}
                    (None, None) => {
                        kernels.push((format!("{stem}_y_jac"), vec![nx, nu, np], vec![c.ny, ny_nx, ny_nu]));
                        kernels.push((format!("{stem}_y_hess"), vec![nx, nu, np, c.ny], vec![nw_nw]));
                    }
                    _ => {
                        return Err(format!(
                            "cost `{name}`: `vx` and `vu` must both be {ny_nx} and {ny_nu} entries or absent"
                        ));
                    }
                }
                match &c.vx_e {
                    Some(vx_e) if vx_e.len() == nye_nx && c.terminal => {}
                    Some(_) => return Err(format!("cost `{name}`: `vx_e` must have {nye_nx} entries")),
                    None if c.terminal => {
                        kernels.push((format!("{stem}_y_e_jac"), vec![nx, np], vec![c.ny_e, nye_nx]));
                        kernels.push((format!("{stem}_y_e_hess"), vec![nx, np, c.ny_e], vec![nx * nx]));
                    }
                    None => {}
                }
                let matrices = [&c.vx, &c.vu, &c.vx_e];
                if matrices.iter().any(|m| m.as_ref().is_some_and(|m| m.iter().any(|v| !v.is_finite()))) {
                    return Err(format!("cost `{name}`: a residual matrix has a non-finite entry"));
                }
            }
            other => return Err(format!("cost `{name}`: unknown kind `{other}` (least_squares or general)")),
        }
        Ok(kernels)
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

    /// The cartpole with declared rows: a linear row (no kernel), a soft
    /// state bound and a hard input bound.
    fn with_rows() -> Manifest {
        let mut m = cartpole();
        let soft = Penalty { l1_lower: 1.0, l1_upper: 0.0, l2_lower: 2.0, l2_upper: 0.0 };
        m.constraints.push(Constraint {
            name: "span".into(),
            lower: Some(-1.0),
            upper: Some(1.0),
            terminal: false,
            initial: true,
            soft: None,
            c: Some(vec![1.0, 0.0, 0.0, 0.0]),
            d: Some(vec![0.5]),
        });
        m.state_bounds.push(Bound { name: "pos".into(), lower: Some(-2.0), upper: None, soft: Some(soft) });
        m.input_bounds.push(Bound { name: "force".into(), lower: Some(-5.0), upper: Some(5.0), soft: None });
        m
    }

    #[test]
    fn declared_rows_are_validated() {
        with_rows().validate().unwrap();
        type Edit = fn(&mut Manifest);
        let cases: [(&str, Edit); 12] = [
            ("constraint `span` has the bounds 2..1", |m| m.constraints[0].lower = Some(2.0)),
            ("state bound `pos`: soft penalty l1_lower is -1", |m| {
                m.state_bounds[0].soft.as_mut().unwrap().l1_lower = -1.0;
            }),
            ("soft penalty l2_upper is NaN", |m| m.state_bounds[0].soft.as_mut().unwrap().l2_upper = f64::NAN),
            ("soft penalty l1_upper is inf", |m| {
                m.constraints[0].soft =
                    Some(Penalty { l1_lower: 0.0, l1_upper: f64::INFINITY, l2_lower: 0.0, l2_upper: 0.0 });
            }),
            ("state bound `theta_dot`: the model has no such state", |m| m.state_bounds[0].name = "theta_dot".into()),
            ("input bound `push`: the model has no such input", |m| m.input_bounds[0].name = "push".into()),
            ("input bound `force` has neither", |m| (m.input_bounds[0].lower, m.input_bounds[0].upper) = (None, None)),
            ("`pos`: a row of that name is listed twice", |m| m.constraints[0].name = "pos".into()),
            ("`c` and `d` must both be 4 and 1 entries", |m| m.constraints[0].d = Some(vec![0.5, 1.0])),
            ("`c` and `d` must both be", |m| m.constraints[0].c = None),
            ("a linear coefficient is not finite", |m| m.constraints[0].c = Some(vec![f64::NAN, 0.0, 0.0, 0.0])),
            ("a linear row cannot be terminal", |m| m.constraints[0].terminal = true),
        ];
        for (needle, break_it) in cases {
            let mut m = with_rows();
            break_it(&mut m);
            let err = m.validate().unwrap_err();
            assert!(err.contains(needle), "expected `{needle}` in `{err}`");
        }
        // A row without `c`, `d` needs the constraint kernel, which cartpole lacks.
        let mut m = with_rows();
        (m.constraints[0].c, m.constraints[0].d) = (None, None);
        assert!(m.validate().unwrap_err().contains("needs exactly one `h_jac` function"));
    }

    #[test]
    fn residual_output_names_are_validated() {
        let m = cartpole();
        let upright = m.costs.iter().position(|c| c.kind == "least_squares").unwrap();
        let calm = m.costs.iter().position(|c| c.kind == "general").unwrap();
        type Edit = fn(&mut Manifest, usize, usize);
        let cases: [(&str, Edit); 4] = [
            ("1 `outputs` for 6 residual rows", |m, ls, _| m.costs[ls].outputs.truncate(1)),
            ("`outputs_e` entry `pos` is not a distinct identifier", |m, ls, _| {
                m.costs[ls].outputs_e[1] = "pos".into();
            }),
            ("entry `Pos` is not", |m, ls, _| m.costs[ls].outputs[0] = "Pos".into()),
            ("a general cost has no residual", |m, _, g| m.costs[g].outputs.push("a".into())),
        ];
        for (needle, break_it) in cases {
            let mut m = cartpole();
            break_it(&mut m, upright, calm);
            let err = m.validate().unwrap_err();
            assert!(err.contains(needle), "expected `{needle}` in `{err}`");
        }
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
        let cases: [(&str, Edit); 9] = [
            ("schema", |m| m.schema = "kestrel-model/0".into()),
            ("Rust keyword", |m| m.name = "loop".into()),
            ("casadi_int", |m| m.codegen_options.casadi_int = "int".into()),
            ("`nx` is", |m| m.nx += 1),
            ("listed twice", |m| m.states[1] = m.states[0].clone()),
            ("exactly one `rk4`", |m| m.functions.retain(|f| f.kind != "rk4")),
            ("exactly one `rk4_psens`", |m| m.functions.retain(|f| f.kind != "rk4_psens")),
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
