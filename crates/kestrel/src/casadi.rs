//! Safe calls into CasADi-generated C functions.
//!
//! This is the only module with `unsafe` code. A [`FunctionDef`] can be
//! built only through an `unsafe` constructor whose contract is CasADi's
//! ABI, so safe code cannot make the runtime call an arbitrary address. A [`CasadiFunction`] owns its
//! own work vectors (sized once from `<fn>_work`), so instances are reentrant
//! and an evaluation allocates nothing.

use core::ffi::c_int;
use core::ptr;

use crate::error::ModelError;

/// CasADi's integer type as pinned by the code generator (`long long int`).
pub type CasadiInt = i64;
/// `int f(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)`.
pub type EvalFn = unsafe extern "C" fn(*const *const f64, *mut *mut f64, *mut CasadiInt, *mut f64, c_int) -> c_int;
/// `int f_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w)`.
pub type WorkFn = unsafe extern "C" fn(*mut CasadiInt, *mut CasadiInt, *mut CasadiInt, *mut CasadiInt) -> c_int;
/// `const casadi_int* f_sparsity_in(casadi_int i)` (and `_out`).
pub type SparsityFn = unsafe extern "C" fn(CasadiInt) -> *const CasadiInt;
/// `casadi_int f_n_in(void)` (and `_n_out`).
pub type CountFn = unsafe extern "C" fn() -> CasadiInt;

const _: () = assert!(core::mem::size_of::<CasadiInt>() == 8);

/// Shape of one dense input or output as the manifest declares it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortShape {
    /// Port name in the CasADi function (`x`, `u`, `p`, `h`, `a`, ...).
    pub name: &'static str,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
}

impl PortShape {
    /// Number of entries (all ports are dense); `usize::MAX` for a shape
    /// too large to count, which no slice matches.
    #[must_use]
    pub const fn len(&self) -> usize {
        self.rows.saturating_mul(self.cols)
    }

    /// Whether the port has no entries.
    #[must_use]
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The entry points of one generated CasADi function and its declared shapes.
///
/// Only [`FunctionDef::new`], an `unsafe fn`, builds one: its fields are
/// private, so safe code cannot hand the runtime a function pointer of its
/// own. The generated bindings (written by `kestrel-build`) are the one
/// intended caller.
///
/// ```compile_fail,E0451
/// // A struct literal does not compile: the fields are private.
/// use kestrel::casadi::FunctionDef;
/// const STRAY: FunctionDef = FunctionDef { symbol: "stray", inputs: &[], outputs: &[] };
/// ```
///
/// ```compile_fail,E0133
/// // Nor does calling the constructor outside `unsafe`.
/// use kestrel::casadi::{CasadiInt, FunctionDef};
/// unsafe extern "C" fn eval(_: *const *const f64, _: *mut *mut f64, _: *mut CasadiInt, _: *mut f64, _: core::ffi::c_int) -> core::ffi::c_int { 0 }
/// unsafe extern "C" fn work(_: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt) -> core::ffi::c_int { 0 }
/// unsafe extern "C" fn count() -> CasadiInt { 0 }
/// unsafe extern "C" fn sparsity(_: CasadiInt) -> *const CasadiInt { core::ptr::null() }
/// let stray = FunctionDef::new("stray", eval, work, count, count, sparsity, sparsity, &[], &[]);
/// ```
///
/// The same call inside `unsafe` compiles (it is the caller's promise that
/// the functions are CasADi's):
///
/// ```no_run
/// # use kestrel::casadi::{CasadiInt, FunctionDef};
/// # unsafe extern "C" fn eval(_: *const *const f64, _: *mut *mut f64, _: *mut CasadiInt, _: *mut f64, _: core::ffi::c_int) -> core::ffi::c_int { 0 }
/// # unsafe extern "C" fn work(_: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt) -> core::ffi::c_int { 0 }
/// # unsafe extern "C" fn count() -> CasadiInt { 0 }
/// # unsafe extern "C" fn sparsity(_: CasadiInt) -> *const CasadiInt { core::ptr::null() }
/// // SAFETY: not upheld here; this example is never run.
/// let def = unsafe { FunctionDef::new("stray", eval, work, count, count, sparsity, sparsity, &[], &[]) };
/// assert_eq!(def.symbol(), "stray");
/// ```
#[derive(Debug, Clone, Copy)]
pub struct FunctionDef {
    symbol: &'static str,
    eval: EvalFn,
    work: WorkFn,
    n_in: CountFn,
    n_out: CountFn,
    sparsity_in: SparsityFn,
    sparsity_out: SparsityFn,
    inputs: &'static [PortShape],
    outputs: &'static [PortShape],
}

impl FunctionDef {
    /// Bundles the entry points of one CasADi-generated function.
    ///
    /// # Safety
    /// The six functions must be the ones CasADi's code generator emitted for
    /// one function named `symbol`, compiled with `casadi_int = long long int`
    /// and `casadi_real = double`: `eval` reads and writes only through the
    /// pointers it is given, within the sizes that `work`, `n_in`, `n_out` and
    /// the sparsity patterns report; `sparsity_in(i)` / `sparsity_out(i)`
    /// return a pointer to a complete static CasADi sparsity pattern (or null)
    /// for every `i`. The runtime relies on this for memory safety; it checks
    /// the declared `inputs` / `outputs` against the compiled sparsity itself.
    #[allow(clippy::too_many_arguments)]
    #[must_use]
    pub const unsafe fn new(
        symbol: &'static str,
        eval: EvalFn,
        work: WorkFn,
        n_in: CountFn,
        n_out: CountFn,
        sparsity_in: SparsityFn,
        sparsity_out: SparsityFn,
        inputs: &'static [PortShape],
        outputs: &'static [PortShape],
    ) -> Self {
        Self { symbol, eval, work, n_in, n_out, sparsity_in, sparsity_out, inputs, outputs }
    }

    /// C symbol, e.g. `quadrotor_rk4_sens`.
    #[must_use]
    pub const fn symbol(&self) -> &'static str {
        self.symbol
    }

    /// Input shapes as the manifest declares them.
    #[must_use]
    pub const fn inputs(&self) -> &'static [PortShape] {
        self.inputs
    }

    /// Output shapes as the manifest declares them.
    #[must_use]
    pub const fn outputs(&self) -> &'static [PortShape] {
        self.outputs
    }
}

/// A callable CasADi function with its own workspace.
///
/// Construction checks the compiled function against the manifest (port
/// counts, shapes, density); [`CasadiFunction::eval`] checks only slice
/// lengths, then calls C.
pub struct CasadiFunction {
    def: FunctionDef,
    arg: Vec<*const f64>,
    res: Vec<*mut f64>,
    iw: Vec<CasadiInt>,
    w: Vec<f64>,
}

// SAFETY: the raw pointers in `arg`/`res` are only set for the duration of one
// `eval` call (which takes `&mut self`) and are nulled afterwards; the C code
// keeps no global state (no static workspaces, `mem` unused for SX functions),
// so moving an instance to another thread is sound. It is not `Sync`.
unsafe impl Send for CasadiFunction {}

impl core::fmt::Debug for CasadiFunction {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CasadiFunction")
            .field("symbol", &self.def.symbol)
            .field("iw", &self.iw.len())
            .field("w", &self.w.len())
            .finish()
    }
}

/// A CasADi sparsity pattern: `[nrow, ncol, colind[ncol+1], row[nnz]]`, or
/// the compact dense form `[nrow, ncol, 1]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sparsity {
    /// Rows.
    pub nrow: usize,
    /// Columns.
    pub ncol: usize,
    /// Structural non-zeros.
    pub nnz: usize,
}

impl Sparsity {
    /// Parses CasADi's sparsity encoding from a slice long enough to hold it.
    ///
    /// # Errors
    /// [`ModelError::Sparsity`] for a malformed header.
    pub fn parse(function: &'static str, encoded: &[CasadiInt]) -> Result<Self, ModelError> {
        let bad = |detail: &str| ModelError::Sparsity { function, detail: detail.to_owned() };
        let [nrow, ncol, third, ..] = *encoded else { return Err(bad("header shorter than 3 entries")) };
        let (nrow, ncol) = (
            usize::try_from(nrow).map_err(|_| bad("negative rows"))?,
            usize::try_from(ncol).map_err(|_| bad("negative columns"))?,
        );
        if third == 1 {
            let nnz = nrow.checked_mul(ncol).ok_or_else(|| bad("more entries than can be counted"))?;
            return Ok(Self { nrow, ncol, nnz });
        }
        // The last column index, colind[ncol], is the number of non-zeros.
        let nnz = ncol
            .checked_add(2)
            .and_then(|last| encoded.get(last).copied())
            .ok_or_else(|| bad("column index shorter than ncol + 1"))?;
        Ok(Self { nrow, ncol, nnz: usize::try_from(nnz).map_err(|_| bad("negative nnz"))? })
    }

    /// Whether every entry is structurally present.
    #[must_use]
    pub fn is_dense(&self) -> bool {
        self.nrow.checked_mul(self.ncol) == Some(self.nnz)
    }
}

/// Reads the sparsity CasADi reports for port `i` of `def`.
fn read_sparsity(def: &FunctionDef, i: usize, input: bool) -> Result<Sparsity, ModelError> {
    let f = if input { def.sparsity_in } else { def.sparsity_out };
    let index = CasadiInt::try_from(i)
        .map_err(|_| ModelError::Sparsity { function: def.symbol, detail: "port index".into() })?;
    // SAFETY: `f` is a generated sparsity accessor; for `i < n_in/n_out` it
    // returns a pointer to a static array that starts with [nrow, ncol, x].
    let head = unsafe { f(index) };
    if head.is_null() {
        return Err(ModelError::Sparsity { function: def.symbol, detail: format!("port {i} has no sparsity") });
    }
    // SAFETY: the header is at least 3 entries long (see above).
    let header = unsafe { core::slice::from_raw_parts(head, 3) };
    let ncol = usize::try_from(header[1]).unwrap_or(0);
    // Compact dense form when the third entry is 1 (colind[0] is always 0
    // otherwise); else the full form has ncol + 1 column indices after the
    // two sizes.
    let len = if header[2] == 1 {
        3
    } else {
        ncol.checked_add(3).ok_or_else(|| ModelError::Sparsity {
            function: def.symbol,
            detail: "more columns than can be counted".into(),
        })?
    };
    // SAFETY: CasADi's encoding guarantees `len` entries in either form.
    let encoded = unsafe { core::slice::from_raw_parts(head, len) };
    Sparsity::parse(def.symbol, encoded)
}

impl CasadiFunction {
    /// Sizes the workspace and checks the compiled function against `def`.
    ///
    /// # Errors
    /// [`ModelError::Sparsity`] or [`ModelError::Manifest`] when the compiled
    /// code and the manifest disagree (a stale `generated/`), and
    /// [`ModelError::Eval`] when `<fn>_work` fails.
    pub fn new(def: &FunctionDef) -> Result<Self, ModelError> {
        let def = *def;
        let (mut sz_arg, mut sz_res, mut sz_iw, mut sz_w) = (0, 0, 0, 0);
        // SAFETY: `work` writes four integers through valid pointers.
        let code = unsafe { (def.work)(&mut sz_arg, &mut sz_res, &mut sz_iw, &mut sz_w) };
        if code != 0 {
            return Err(ModelError::Eval { function: def.symbol, code });
        }
        // SAFETY: plain getters without arguments.
        let (n_in, n_out) = unsafe { ((def.n_in)(), (def.n_out)()) };
        let mismatch = |detail: String| ModelError::Manifest { function: def.symbol, detail };
        if usize::try_from(n_in).ok() != Some(def.inputs.len())
            || usize::try_from(n_out).ok() != Some(def.outputs.len())
        {
            return Err(mismatch(format!(
                "compiled with {n_in} inputs and {n_out} outputs, manifest lists {} and {}",
                def.inputs.len(),
                def.outputs.len()
            )));
        }
        for (input, ports) in [(true, def.inputs), (false, def.outputs)] {
            for (i, port) in ports.iter().enumerate() {
                let sp = read_sparsity(&def, i, input)?;
                if sp.nrow != port.rows || sp.ncol != port.cols || !sp.is_dense() {
                    return Err(mismatch(format!(
                        "port `{}` is {}x{} with {} non-zeros, manifest says dense {}x{}",
                        port.name, sp.nrow, sp.ncol, sp.nnz, port.rows, port.cols
                    )));
                }
            }
        }
        let size = |n: CasadiInt| usize::try_from(n).map_err(|_| mismatch(format!("negative work size {n}")));
        let (sz_arg, sz_res) = (size(sz_arg)?.max(def.inputs.len()), size(sz_res)?.max(def.outputs.len()));
        Ok(Self {
            def,
            arg: vec![ptr::null(); sz_arg],
            res: vec![ptr::null_mut(); sz_res],
            iw: vec![0; size(sz_iw)?],
            w: vec![0.0; size(sz_w)?],
        })
    }

    /// The C symbol of this function.
    #[must_use]
    pub fn symbol(&self) -> &'static str {
        self.def.symbol
    }

    /// The declared shapes.
    #[must_use]
    pub fn definition(&self) -> &FunctionDef {
        &self.def
    }

    /// Evaluates the function: `inputs[i]` and `outputs[j]` are the dense,
    /// column-major entries of each port.
    ///
    /// # Errors
    /// [`ModelError::Arity`] or [`ModelError::Dimension`] for wrong counts or
    /// lengths (nothing is called), [`ModelError::Eval`] when CasADi returns a
    /// non-zero code.
    pub fn eval(&mut self, inputs: &[&[f64]], outputs: &mut [&mut [f64]]) -> Result<(), ModelError> {
        let function = self.def.symbol;
        if inputs.len() != self.def.inputs.len() || outputs.len() != self.def.outputs.len() {
            return Err(ModelError::Arity {
                function,
                expected: (self.def.inputs.len(), self.def.outputs.len()),
                got: (inputs.len(), outputs.len()),
            });
        }
        for (port, data) in self.def.inputs.iter().zip(inputs.iter()) {
            if data.len() != port.len() {
                return Err(ModelError::Dimension { what: port.name, expected: port.len(), got: data.len() });
            }
        }
        for (port, data) in self.def.outputs.iter().zip(outputs.iter()) {
            if data.len() != port.len() {
                return Err(ModelError::Dimension { what: port.name, expected: port.len(), got: data.len() });
            }
        }
        for (slot, data) in self.arg.iter_mut().zip(inputs.iter()) {
            *slot = data.as_ptr();
        }
        for (slot, data) in self.res.iter_mut().zip(outputs.iter_mut()) {
            *slot = data.as_mut_ptr();
        }
        // SAFETY: `arg`/`res` hold at least `sz_arg`/`sz_res` entries (the
        // tail is CasADi scratch), the first n_in/n_out point at slices whose
        // lengths were checked against the dense shapes verified in `new`,
        // and `iw`/`w` have the sizes `<fn>_work` asked for.
        let code = unsafe {
            (self.def.eval)(self.arg.as_ptr(), self.res.as_mut_ptr(), self.iw.as_mut_ptr(), self.w.as_mut_ptr(), 0)
        };
        self.arg.iter_mut().for_each(|p| *p = ptr::null());
        self.res.iter_mut().for_each(|p| *p = ptr::null_mut());
        if code != 0 {
            return Err(ModelError::Eval { function, code });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_compact_dense_and_full_forms() {
        let dense = Sparsity::parse("f", &[3, 2, 1]).unwrap();
        assert_eq!((dense.nrow, dense.ncol, dense.nnz), (3, 2, 6));
        assert!(dense.is_dense());
        // 2x2 with entries (0,0) and (1,1): colind [0, 1, 2], rows [0, 1]
        let diag = Sparsity::parse("f", &[2, 2, 0, 1, 2, 0, 1]).unwrap();
        assert_eq!(diag.nnz, 2);
        assert!(!diag.is_dense());
        assert!(Sparsity::parse("f", &[2]).is_err());
        assert!(Sparsity::parse("f", &[-1, 2, 1]).is_err());
    }

    /// Sizes from a malformed pattern or shape are errors or mismatches,
    /// never an arithmetic overflow.
    #[test]
    fn huge_sizes_do_not_overflow() {
        assert!(Sparsity::parse("f", &[CasadiInt::MAX, CasadiInt::MAX, 1]).is_err());
        assert!(Sparsity::parse("f", &[2, CasadiInt::MAX, 0, 1]).is_err());
        assert!(!Sparsity { nrow: usize::MAX, ncol: 2, nnz: 0 }.is_dense());
        assert_eq!(PortShape { name: "x", rows: usize::MAX, cols: 2 }.len(), usize::MAX);
    }
}
