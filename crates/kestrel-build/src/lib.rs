//! Build-script helper for [kestrel](https://docs.rs/kestrel): compiles the
//! C kernels that `kestrel-codegen` generated for your models and writes one
//! typed Rust module per model into `OUT_DIR`.
//!
//! ```no_run
//! // build.rs
//! fn main() {
//!     kestrel_build::Models::new("generated")
//!         .regenerate_from("models") // only under `--features regen`
//!         .compile()
//!         .unwrap_or_else(|e| e.exit());
//! }
//! ```
//!
//! and in the crate, `pub mod models { kestrel::include_models!(); }`.
//!
//! Each `generated/<model>/` holds `<model>.c`, `<model>.h` and
//! `manifest.json`. The helper reads only the manifest (a serde type with
//! unknown fields rejected, see [`manifest`]); it never parses C. With the
//! crate feature `regen` enabled (`CARGO_FEATURE_REGEN`), it first runs
//! `python -m kestrel_codegen generate <sources> --out <generated>` with the
//! interpreter [`find_python`] finds, so the generated files in the source
//! tree are rewritten: that is a developer action, and the files are meant
//! to be committed.

#![deny(missing_docs)]
// The crate example is a whole build.rs: its `fn main` is the point.
#![allow(clippy::needless_doctest_main)]

pub mod manifest;

use std::env;
use std::fmt::{self, Write as _};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

pub use manifest::Manifest;

/// What went wrong, with a message that says what to do.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be read or written.
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A manifest is malformed or inconsistent.
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// No generated model was found.
    NoModels(PathBuf),
    /// No usable Python interpreter, or `kestrel_codegen` is not importable.
    Python(String),
    /// `kestrel-codegen` ran and failed.
    Codegen(String),
    /// The C compiler failed.
    Compile(String),
    /// A cargo variable is missing (not run from a build script).
    Environment(&'static str),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Manifest { path, detail } => {
                write!(f, "{}: {detail}; regenerate with `cargo build --features regen`", path.display())
            }
            Self::NoModels(dir) => write!(
                f,
                "{} holds no generated model (a folder with manifest.json); generate one with \
                 `kestrel-codegen generate <model.py> --out {}` or `cargo build --features regen`",
                dir.display(),
                dir.display()
            ),
            Self::Python(message) | Self::Codegen(message) | Self::Compile(message) => f.write_str(message),
            Self::Environment(var) => write!(f, "{var} is not set: kestrel-build runs inside a cargo build script"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl Error {
    /// Prints the error for cargo (as warnings, which cargo shows, and on
    /// stderr) and exits the build script with status 1.
    pub fn exit(&self) -> ! {
        let message = self.to_string();
        for line in message.lines() {
            println!("cargo:warning={line}");
        }
        eprintln!("error: {message}");
        std::process::exit(1)
    }
}

/// A model read from its folder: the manifest and where its C file is.
#[derive(Debug, Clone)]
pub struct GeneratedModel {
    /// The parsed, validated manifest.
    pub manifest: Manifest,
    /// `<folder>/<name>.c`.
    pub c_file: PathBuf,
}

/// The models of one `generated/` folder, to compile and bind.
#[derive(Debug, Clone)]
pub struct Models {
    generated: PathBuf,
    runtime: String,
    sources: Option<PathBuf>,
    codegen_package: Option<PathBuf>,
    output: String,
}

impl Models {
    /// The models in `generated` (relative paths are taken from the crate
    /// root, `CARGO_MANIFEST_DIR`).
    #[must_use]
    pub fn new(generated: impl Into<PathBuf>) -> Self {
        Self {
            generated: generated.into(),
            runtime: "::kestrel".into(),
            sources: None,
            codegen_package: None,
            output: "kestrel_models.rs".into(),
        }
    }

    /// The path under which the generated modules name the runtime crate
    /// (default `::kestrel`; set it if you renamed the dependency).
    #[must_use]
    pub fn runtime_path(mut self, path: impl Into<String>) -> Self {
        self.runtime = path.into();
        self
    }

    /// The model sources (a `.py` model file or a folder of them) that
    /// `--features regen` regenerates `generated` from. Without it the
    /// feature is an error, so it can never silently do nothing.
    #[must_use]
    pub fn regenerate_from(mut self, sources: impl Into<PathBuf>) -> Self {
        self.sources = Some(sources.into());
        self
    }

    /// Runs codegen from this `kestrel_codegen` source tree (put on
    /// `PYTHONPATH`) instead of the installed package: for working on the
    /// code generator itself.
    #[must_use]
    pub fn codegen_package(mut self, dir: impl Into<PathBuf>) -> Self {
        self.codegen_package = Some(dir.into());
        self
    }

    /// The file name in `OUT_DIR` (default `kestrel_models.rs`, which
    /// [`kestrel::include_models!`](https://docs.rs/kestrel) includes).
    #[must_use]
    pub fn output_file(mut self, name: impl Into<String>) -> Self {
        self.output = name.into();
        self
    }

    /// Regenerates (under `--features regen`), validates every manifest,
    /// compiles the C and writes the bindings. Returns the models.
    ///
    /// With GCC on x86-64 Linux (glibc) every exported function of the C is
    /// compiled twice, for AVX2 and for baseline x86-64, and the loader
    /// picks the copy the CPU runs; both round alike (no FMA).
    /// `KESTREL_C_CPU_DISPATCH=0` in the build's environment compiles the
    /// baseline copy only.
    ///
    /// # Errors
    /// See [`Error`]; every message says what to do.
    pub fn compile(self) -> Result<Vec<GeneratedModel>, Error> {
        let root = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").ok_or(Error::Environment("CARGO_MANIFEST_DIR"))?);
        let out_dir = PathBuf::from(env::var_os("OUT_DIR").ok_or(Error::Environment("OUT_DIR"))?);
        let generated = root.join(&self.generated);
        println!("cargo:rerun-if-changed={}", generated.display());

        if env::var_os("CARGO_FEATURE_REGEN").is_some() {
            let sources = self.sources.as_ref().map(|s| root.join(s)).ok_or_else(|| {
                Error::Codegen(
                    "the `regen` feature is on, but build.rs names no model sources: call \
                     `Models::regenerate_from(\"<model.py or folder>\")`"
                        .into(),
                )
            })?;
            let package = self.codegen_package.as_ref().map(|p| root.join(p));
            regenerate(&sources, &generated, package.as_deref())?;
        }

        let models = read_models(&generated)?;
        let package = env::var("CARGO_PKG_NAME").map_err(|_| Error::Environment("CARGO_PKG_NAME"))?;
        let mut build = cc::Build::new();
        build
            .opt_level(3)
            .warnings(false)
            .flag_if_supported("-Wno-unused-parameter")
            .flag_if_supported("-fno-math-errno")
            .cargo_warnings(false);
        if dispatches_on_cpu(&build) {
            // Every exported CasADi function gets an AVX2 and a baseline
            // copy, chosen once by the loader (GCC's `target_clones`, an
            // ifunc); `flatten` pulls the static body into each copy, or the
            // clones would only wrap a baseline call. Without `-mfma` the
            // AVX2 copy rounds exactly as the baseline one.
            build.define("CASADI_SYMBOL_EXPORT", Some(CPU_DISPATCH_ATTRIBUTE));
        }
        let mut bindings = format!("// @generated by kestrel-build from {}\n", self.generated.display());
        for model in &models {
            build.file(&model.c_file);
            bindings.push_str(&bindings_for(&model.manifest, &self.runtime));
        }
        // One archive name per crate: two crates' archives of the same name
        // would shadow each other at link time.
        let archive = format!("kestrel_models_{}", package.replace('-', "_"));
        build.try_compile(&archive).map_err(|e| Error::Compile(format!("compiling the generated C failed: {e}")))?;

        let out = out_dir.join(&self.output);
        fs::write(&out, bindings).map_err(|source| Error::Io { path: out, source })?;
        Ok(models)
    }
}

/// What `CASADI_SYMBOL_EXPORT` expands to when the generated C dispatches
/// on the CPU.
const CPU_DISPATCH_ATTRIBUTE: &str = "__attribute__((target_clones(\"avx2\",\"default\"),flatten))";

/// Whether the generated C is compiled with an AVX2 copy of each function:
/// GCC (clang's `target_clones` is younger) targeting x86-64 Linux with
/// glibc (the clones are ifuncs), unless `KESTREL_C_CPU_DISPATCH=0`.
fn dispatches_on_cpu(build: &cc::Build) -> bool {
    println!("cargo:rerun-if-env-changed=KESTREL_C_CPU_DISPATCH");
    if env::var_os("KESTREL_C_CPU_DISPATCH").is_some_and(|v| v == "0") {
        return false;
    }
    let target = |var: &str| env::var(var).unwrap_or_default();
    if target("CARGO_CFG_TARGET_ARCH") != "x86_64"
        || target("CARGO_CFG_TARGET_OS") != "linux"
        || target("CARGO_CFG_TARGET_ENV") != "gnu"
    {
        return false;
    }
    build.try_get_compiler().is_ok_and(|c| c.is_like_gnu() && !c.is_like_clang())
}

/// Reads and validates every `<dir>/<model>/manifest.json`, sorted by name.
///
/// # Errors
/// [`Error::Io`], [`Error::Manifest`] or [`Error::NoModels`].
pub fn read_models(generated: &Path) -> Result<Vec<GeneratedModel>, Error> {
    let io = |source| Error::Io { path: generated.to_path_buf(), source };
    let mut dirs = Vec::new();
    for entry in fs::read_dir(generated).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.join("manifest.json").is_file() {
            dirs.push(path);
        }
    }
    if dirs.is_empty() {
        return Err(Error::NoModels(generated.to_path_buf()));
    }
    dirs.sort();
    dirs.iter().map(|dir| read_model(dir)).collect()
}

fn read_model(dir: &Path) -> Result<GeneratedModel, Error> {
    let path = dir.join("manifest.json");
    let text = fs::read_to_string(&path).map_err(|source| Error::Io { path: path.clone(), source })?;
    let bad = |detail: String| Error::Manifest { path: path.clone(), detail };
    let manifest = Manifest::from_json(&text).map_err(bad)?;
    manifest.validate().map_err(bad)?;
    let folder = dir.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    if manifest.name != folder {
        return Err(bad(format!("model `{}` lives in folder `{folder}`; they must match", manifest.name)));
    }
    let c_file = dir.join(format!("{}.c", manifest.name));
    if !c_file.is_file() {
        return Err(bad(format!("{} is missing", c_file.display())));
    }
    println!("cargo:rerun-if-changed={}", c_file.display());
    Ok(GeneratedModel { manifest, c_file })
}

/// The Rust module of one model, naming the runtime crate as `runtime`.
#[must_use]
pub fn bindings_for(m: &Manifest, runtime: &str) -> String {
    let (nx, nu, np) = (m.nx, m.nu, m.np);
    let (ty, module) = (m.type_name(), &m.name);
    let quoted =
        |names: &mut dyn Iterator<Item = &String>| names.map(|n| format!("{n:?}")).collect::<Vec<_>>().join(", ");
    let mut out = String::new();
    // `write!` into a String cannot fail.
    let _ = write!(
        out,
        "\n/// Model `{module}`: {doc}\n///\n/// Generated by CasADi {cv} from sources with sha256 `{sha}`.\npub mod {module} {{\n    \
         use {runtime}::casadi::{{CasadiInt, FunctionDef, PortShape}};\n    use core::ffi::c_int;\n\n    \
         // SAFETY (of the declarations): these are the CasADi C functions compiled from\n    \
         // `{module}.c`; their signatures are CasADi's fixed ABI with the integer and real\n    \
         // types the manifest pins and kestrel-build checked.\n    unsafe extern \"C\" {{\n",
        doc = m.doc,
        cv = m.casadi_version,
        sha = m.source_sha256
    );
    for f in &m.functions {
        let s = &f.symbol;
        let _ = write!(
            out,
            "        fn {s}(arg: *const *const f64, res: *mut *mut f64, iw: *mut CasadiInt, w: *mut f64, mem: c_int) -> c_int;\n        \
             fn {s}_work(sz_arg: *mut CasadiInt, sz_res: *mut CasadiInt, sz_iw: *mut CasadiInt, sz_w: *mut CasadiInt) -> c_int;\n        \
             fn {s}_n_in() -> CasadiInt;\n        fn {s}_n_out() -> CasadiInt;\n        \
             fn {s}_sparsity_in(i: CasadiInt) -> *const CasadiInt;\n        fn {s}_sparsity_out(i: CasadiInt) -> *const CasadiInt;\n"
        );
    }
    let _ = write!(
        out,
        "    }}\n\n    /// Number of states.\n    pub const NX: usize = {nx};\n    /// Number of inputs.\n    pub const NU: usize = {nu};\n    \
         /// Number of parameters.\n    pub const NP: usize = {np};\n\n"
    );
    let index_module = |out: &mut String, name: &str, what: &str, names: &[&String]| {
        let _ = writeln!(out, "    /// Indices of the {what} of `{module}`.\n    pub mod {name} {{");
        for (i, n) in names.iter().enumerate() {
            let _ = writeln!(
                out,
                "        /// Index of `{n}`.\n        pub const {}: usize = {i};",
                n.to_ascii_uppercase()
            );
        }
        out.push_str("    }\n");
    };
    index_module(&mut out, "state", "states", &m.states.iter().collect::<Vec<_>>());
    index_module(&mut out, "input", "inputs", &m.inputs.iter().collect::<Vec<_>>());
    index_module(&mut out, "param", "parameters", &m.parameters.iter().map(|p| &p.name).collect::<Vec<_>>());
    let kernel_rows: Vec<&manifest::Constraint> = m.constraints.iter().filter(|c| !c.is_linear()).collect();
    let linear_rows: Vec<&manifest::Constraint> = m.constraints.iter().filter(|c| c.is_linear()).collect();
    if !kernel_rows.is_empty() {
        index_module(
            &mut out,
            "constraint",
            "path-constraint rows of the constraint kernel",
            &kernel_rows.iter().map(|c| &c.name).collect::<Vec<_>>(),
        );
    }

    if !m.costs.is_empty() {
        index_module(&mut out, "cost", "declared costs", &m.costs.iter().map(|c| &c.name).collect::<Vec<_>>());
    }

    for f in &m.functions {
        let ports = |ports: &[manifest::Port]| {
            ports
                .iter()
                .map(|p| format!("PortShape {{ name: {:?}, rows: {}, cols: {} }}", p.name, p.rows, p.cols))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = write!(
            out,
            "\n    // SAFETY: the six entry points are the ones CasADi generated for `{sym}`\n    \
             // (declared above, same ABI); the shapes are the manifest's, and the runtime\n    \
             // checks them against the compiled sparsity before the first call.\n    \
             const {upper}: FunctionDef = unsafe {{\n        FunctionDef::new(\n            {sym:?},\n            {sym},\n            \
             {sym}_work,\n            {sym}_n_in,\n            {sym}_n_out,\n            {sym}_sparsity_in,\n            \
             {sym}_sparsity_out,\n            &[{ins}],\n            &[{outs}],\n        )\n    }};\n",
            upper = f.kind.to_ascii_uppercase(),
            sym = f.symbol,
            ins = ports(&f.inputs),
            outs = ports(&f.outputs),
        );
    }

    let defaults = m.parameters.iter().map(|p| format!("{:?}", p.default)).collect::<Vec<_>>().join(", ");
    let bound = |b: Option<f64>, none: &str| b.map_or_else(|| none.to_string(), |v| format!("{v:?}"));
    let soft = |p: Option<&manifest::Penalty>| {
        p.map_or_else(
            || "None".to_string(),
            |p| {
                format!(
                    "Some({runtime}::ocp::SoftPenalty {{ l1_lower: {:?}, l1_upper: {:?}, l2_lower: {:?}, l2_upper: {:?} }})",
                    p.l1_lower, p.l1_upper, p.l2_lower, p.l2_upper
                )
            },
        )
    };
    let floats = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    let rows = kernel_rows
        .iter()
        .map(|c| {
            format!(
                "{runtime}::model::ConstraintRow {{ name: {:?}, lower: {}, upper: {}, terminal: {}, initial: {}, soft: {} }}",
                c.name,
                bound(c.lower, "f64::NEG_INFINITY"),
                bound(c.upper, "f64::INFINITY"),
                c.terminal,
                c.initial,
                soft(c.soft.as_ref()),
            )
        })
        .collect::<Vec<_>>()
        .join(",\n            ");
    let linear = linear_rows
        .iter()
        .map(|c| {
            format!(
                "{runtime}::model::LinearRow {{ name: {:?}, lower: {}, upper: {}, initial: {}, soft: {}, c: &[{}], d: &[{}] }}",
                c.name,
                bound(c.lower, "f64::NEG_INFINITY"),
                bound(c.upper, "f64::INFINITY"),
                c.initial,
                soft(c.soft.as_ref()),
                floats(c.c.as_deref().unwrap_or_default()),
                floats(c.d.as_deref().unwrap_or_default()),
            )
        })
        .collect::<Vec<_>>()
        .join(",\n            ");
    let bounds = |list: &[manifest::Bound], names: &[String]| {
        list.iter()
            .map(|b| {
                format!(
                    "{runtime}::model::BoundRow {{ name: {:?}, index: {}, lower: {}, upper: {}, soft: {} }}",
                    b.name,
                    names.iter().position(|n| *n == b.name).unwrap_or_default(),
                    bound(b.lower, "f64::NEG_INFINITY"),
                    bound(b.upper, "f64::INFINITY"),
                    soft(b.soft.as_ref()),
                )
            })
            .collect::<Vec<_>>()
            .join(",\n            ")
    };
    let state_bounds = bounds(&m.state_bounds, &m.states);
    let input_bounds = bounds(&m.input_bounds, &m.inputs);
    let constraint_kernel = if kernel_rows.is_empty() { "None" } else { "Some(H_JAC)" };
    let constraint_hessian = if kernel_rows.is_empty() { "None" } else { "Some(H_HESS)" };
    let costs = m.costs.iter().map(|c| cost_def(m, c, runtime)).collect::<Vec<_>>().join(",\n            ");
    let _ = writeln!(
        out,
        "\n    /// The `{module}` model: implements [`{runtime}::Model`] over its generated kernels.\n    \
         #[derive(Debug, Clone, Copy, Default)]\n    pub struct {ty};\n\n    \
         impl {runtime}::Model<{nx}, {nu}, {np}> for {ty} {{\n        const NAME: &'static str = {module:?};\n        \
         const STATE_NAMES: [&'static str; {nx}] = [{states}];\n        \
         const INPUT_NAMES: [&'static str; {nu}] = [{inputs}];\n        \
         const PARAMETER_NAMES: [&'static str; {np}] = [{params}];\n        \
         const DEFAULT_PARAMETERS: [f64; {np}] = [{defaults}];\n        \
         const SOURCE_SHA256: &'static str = {sha:?};\n        \
         const KERNELS: {runtime}::model::KernelDefs =\n            \
         {runtime}::model::KernelDefs {{ ode: ODE, ode_jac: ODE_JAC, rk4: RK4, rk4_sens: RK4_SENS }};\n        \
         const CONSTRAINTS: &'static [{runtime}::model::ConstraintRow] = &[\n            {rows}\n        ];\n        \
         const LINEAR_CONSTRAINTS: &'static [{runtime}::model::LinearRow] = &[\n            {linear}\n        ];\n        \
         const STATE_BOUNDS: &'static [{runtime}::model::BoundRow] = &[\n            {state_bounds}\n        ];\n        \
         const INPUT_BOUNDS: &'static [{runtime}::model::BoundRow] = &[\n            {input_bounds}\n        ];\n        \
         const CONSTRAINT_KERNEL: Option<FunctionDef> = {constraint_kernel};\n        \
         const DYNAMICS_HESSIAN: Option<FunctionDef> = Some(RK4_HESS);\n        \
         const PARAMETER_SENSITIVITY: Option<FunctionDef> = Some(RK4_PSENS);\n        \
         const CONSTRAINT_HESSIAN: Option<FunctionDef> = {constraint_hessian};\n        \
         const COSTS: &'static [{runtime}::model::CostDef] = &[\n            {costs}\n        ];\n    }}\n\n    \
         /// The compiled kernels of `{module}`, ready to evaluate.\n    \
         pub type Kernels = {runtime}::model::Kernels<{ty}, {nx}, {nu}, {np}>;\n    \
         /// An OCP over `{module}`.\n    pub type Ocp = {runtime}::ocp::Ocp<{nx}, {nu}, {np}>;\n    \
         /// The SQP / RTI solver for `{module}`.\n    pub type Solver = {runtime}::sqp::Solver<{ty}, {nx}, {nu}, {np}>;\n}}",
        states = quoted(&mut m.states.iter()),
        inputs = quoted(&mut m.inputs.iter()),
        params = quoted(&mut m.parameters.iter().map(|p| &p.name)),
        sha = m.source_sha256,
    );
    out
}

/// The `CostDef` literal of cost `c` of model `m`; its kernels are the
/// `FunctionDef` constants named after their kinds.
fn cost_def(m: &Manifest, c: &manifest::Cost, runtime: &str) -> String {
    let stem = c.kind_prefix().to_ascii_uppercase();
    let has = |suffix: &str| {
        let kind = format!("{}_{suffix}", c.kind_prefix());
        if m.functions.iter().any(|f| f.kind == kind) {
            format!("Some({stem}_{})", suffix.to_ascii_uppercase())
        } else {
            "None".into()
        }
    };
    let matrix = |v: &Option<Vec<f64>>| {
        v.as_ref().map_or_else(
            || "None".to_string(),
            |v| format!("Some(&[{}])", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ")),
        )
    };
    let (kind, stage, stage_hessian, terminal, terminal_hessian) = if c.kind == "general" {
        ("General", has("l"), "None".to_string(), has("l_e"), "None".to_string())
    } else {
        ("LeastSquares", has("y_jac"), has("y_hess"), has("y_e_jac"), has("y_e_hess"))
    };
    format!(
        "{runtime}::model::CostDef {{ name: {name:?}, kind: {runtime}::model::CostKind::{kind}, terminal: {t}, ny: {ny}, ny_e: {ny_e}, \
         outputs: &[{outputs}], outputs_e: &[{outputs_e}], vx: {vx}, vu: {vu}, vx_e: {vx_e}, stage: {stage}, stage_hessian: {stage_hessian}, terminal_kernel: {terminal}, \
         terminal_hessian: {terminal_hessian} }}",
        name = c.name,
        t = c.terminal,
        ny = c.ny,
        ny_e = c.ny_e,
        outputs = c.outputs.iter().map(|n| format!("{n:?}")).collect::<Vec<_>>().join(", "),
        outputs_e = c.outputs_e.iter().map(|n| format!("{n:?}")).collect::<Vec<_>>().join(", "),
        vx = matrix(&c.vx),
        vu = matrix(&c.vu),
        vx_e = matrix(&c.vx_e),
    )
}

/// The Python interpreter for code generation, in pyo3-build-config's
/// documented order, after kestrel's own variable:
///
/// 1. `KESTREL_PYTHON`, then `PYO3_PYTHON`: when set, it must run, or this
///    is an error naming the variable (never silently skipped);
/// 2. the active virtualenv (`VIRTUAL_ENV`), else the active conda
///    environment (`CONDA_PREFIX`); both set at once is ambiguous and both
///    are skipped, as pyo3 does;
/// 3. `python`, then `python3` on `PATH`, whichever is Python 3.
///
/// In an environment the interpreter is `bin/python`, on Windows
/// `Scripts\python.exe` (virtualenv) or `python.exe` (conda).
///
/// # Errors
/// [`Error::Python`] saying what was tried.
pub fn find_python() -> Result<PathBuf, Error> {
    for var in ["KESTREL_PYTHON", "PYO3_PYTHON", "VIRTUAL_ENV", "CONDA_PREFIX", "PATH"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    find_python_in(|var| env::var_os(var))
}

/// [`find_python`] over the variables `var` returns (for tests).
fn find_python_in(var: impl Fn(&str) -> Option<std::ffi::OsString>) -> Result<PathBuf, Error> {
    for name in ["KESTREL_PYTHON", "PYO3_PYTHON"] {
        if let Some(value) = var(name) {
            let path = PathBuf::from(value);
            return match python_version(&path) {
                Ok(_) => Ok(path),
                Err(why) => Err(Error::Python(format!("{name}={} {why}; fix or unset {name}", path.display()))),
            };
        }
    }
    let windows = cfg!(windows);
    let environment = match (var("VIRTUAL_ENV"), var("CONDA_PREFIX")) {
        (Some(venv), None) => {
            let venv = PathBuf::from(venv);
            Some(if windows { venv.join("Scripts").join("python.exe") } else { venv.join("bin").join("python") })
        }
        (None, Some(conda)) => {
            let conda = PathBuf::from(conda);
            Some(if windows { conda.join("python.exe") } else { conda.join("bin").join("python") })
        }
        _ => None,
    };
    let mut tried = Vec::new();
    for candidate in environment.into_iter().chain(["python", "python3"].map(PathBuf::from)) {
        match python_version(&candidate) {
            Ok(_) => return Ok(candidate),
            Err(why) => tried.push(format!("{} {why}", candidate.display())),
        }
    }
    Err(Error::Python(format!(
        "code generation needs Python 3 with kestrel-codegen; none found ({}). Set KESTREL_PYTHON to an \
         interpreter that has it (`python3 -m pip install <kestrel>/codegen`)",
        tried.join("; ")
    )))
}

/// `Ok(version)` if `python` runs and is Python 3, else why not.
fn python_version(python: &Path) -> Result<String, String> {
    let out = Command::new(python).arg("--version").output().map_err(|e| format!("does not run ({e})"))?;
    let version = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    let version = version.trim().to_owned();
    if out.status.success() && version.starts_with("Python 3") {
        Ok(version)
    } else {
        Err(format!("is not Python 3 (`--version` said `{version}`)"))
    }
}

/// Runs `python -m kestrel_codegen generate <sources> --out <generated>`.
fn regenerate(sources: &Path, generated: &Path, package: Option<&Path>) -> Result<(), Error> {
    println!("cargo:rerun-if-changed={}", sources.display());
    if let Some(package) = package {
        println!("cargo:rerun-if-changed={}", package.display());
    }
    let python = find_python()?;
    let python_path = package.map(|p| python_path_with(p, env::var_os("PYTHONPATH").as_deref())).transpose()?;
    let command = |args: &[&std::ffi::OsStr]| {
        let mut c = Command::new(&python);
        c.args(args).env("PYTHONDONTWRITEBYTECODE", "1");
        if let Some(path) = &python_path {
            c.env("PYTHONPATH", path);
        }
        c
    };
    let probe = command(&["-c".as_ref(), "import kestrel_codegen".as_ref()])
        .output()
        .map_err(|e| Error::Python(format!("cannot run {}: {e}", python.display())))?;
    if !probe.status.success() {
        return Err(Error::Python(format!(
            "{} cannot import kestrel_codegen; install it with `{} -m pip install <kestrel>/codegen` \
             (or point KESTREL_PYTHON at an interpreter that has it)",
            python.display(),
            python.display()
        )));
    }
    let output = command(&[
        "-m".as_ref(),
        "kestrel_codegen".as_ref(),
        "generate".as_ref(),
        sources.as_os_str(),
        "--out".as_ref(),
        generated.as_os_str(),
    ])
    .output()
    .map_err(|e| Error::Python(format!("cannot run {}: {e}", python.display())))?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    if output.status.success() {
        Ok(())
    } else {
        Err(Error::Codegen(format!("kestrel-codegen failed ({}): {}", output.status, stderr.trim())))
    }
}

/// `PYTHONPATH` with `package` first, then the entries of `current`.
///
/// # Errors
/// [`Error::Python`] when a path holds the list separator (`:`, on Windows
/// `;`): it cannot be put on the list, and codegen would otherwise run the
/// installed package instead.
fn python_path_with(package: &Path, current: Option<&std::ffi::OsStr>) -> Result<std::ffi::OsString, Error> {
    let mut paths = vec![package.to_path_buf()];
    // An unset or empty variable adds no (empty, i.e. current-folder) entry.
    paths.extend(current.filter(|c| !c.is_empty()).map(env::split_paths).into_iter().flatten());
    env::join_paths(paths).map_err(|e| {
        Error::Python(format!("cannot put {} on PYTHONPATH ({e}); move or rename the folder", package.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_codegen_package_goes_first_on_pythonpath_or_is_an_error() {
        let sep = if cfg!(windows) { ";" } else { ":" };
        let current = format!("/a{sep}/b");
        let path = python_path_with(Path::new("/src/codegen"), Some(current.as_ref())).unwrap();
        assert_eq!(path, std::ffi::OsString::from(format!("/src/codegen{sep}/a{sep}/b")));
        assert_eq!(python_path_with(Path::new("/src/codegen"), None).unwrap(), "/src/codegen");
        assert_eq!(python_path_with(Path::new("/src/codegen"), Some("".as_ref())).unwrap(), "/src/codegen");
        // Before, such a folder silently emptied PYTHONPATH.
        let odd = format!("/src/odd{sep}name");
        let err = python_path_with(Path::new(&odd), None).unwrap_err().to_string();
        assert!(err.contains("cannot put") && err.contains(&odd), "{err}");
    }

    #[test]
    fn an_explicit_interpreter_that_does_not_exist_is_an_error_naming_it() {
        let err = find_python_in(|v| (v == "KESTREL_PYTHON").then(|| "/no/such/python".into())).unwrap_err();
        let message = err.to_string();
        assert!(message.contains("KESTREL_PYTHON=/no/such/python does not run"), "{message}");
        // PYO3_PYTHON is just as strict, and KESTREL_PYTHON wins over it.
        let err = find_python_in(|v| (v == "PYO3_PYTHON").then(|| "/no/such/python3".into())).unwrap_err();
        assert!(err.to_string().contains("PYO3_PYTHON=/no/such/python3"), "{err}");
    }

    #[test]
    fn a_virtualenv_without_python_is_skipped_and_reported() {
        let result = find_python_in(|v| (v == "VIRTUAL_ENV").then(|| "/no/such/venv".into()));
        // Falls through to `python` / `python3` on PATH, which may exist here;
        // if none does, the message lists the venv's interpreter first.
        if let Err(err) = result {
            let message = err.to_string();
            let expected = if cfg!(windows) { "Scripts" } else { "/no/such/venv/bin/python" };
            assert!(message.contains(expected), "{message}");
        }
    }

    #[test]
    fn bindings_name_the_runtime_by_the_given_path() {
        let text = include_str!("../tests/data/cartpole_manifest.json");
        let manifest = Manifest::from_json(text).unwrap();
        let code = bindings_for(&manifest, "::my_kestrel");
        assert!(code.contains("impl ::my_kestrel::Model<4, 1, 4> for Cartpole"), "{code}");
        assert!(code.contains("unsafe {\n        FunctionDef::new("), "{code}");
        assert!(code.contains("const PARAMETER_SENSITIVITY: Option<FunctionDef> = Some(RK4_PSENS);"), "{code}");
        assert!(!code.contains("crate::"), "generated code must not name `crate::` paths");
    }
}
