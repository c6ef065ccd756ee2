//! `verify::Checks` on a hand-written model without states (kestrel-build
//! rejects one, but the `Model` trait is safe to implement): a typed error
//! naming the bad-input check, not a panic.
//!
//! The kernels are stand-ins with CasADi's ABI: one input `u` (1×1), the
//! other ports empty, nothing computed.

use core::ffi::c_int;

use kestrel::Model;
use kestrel::casadi::{CasadiInt, FunctionDef, PortShape};
use kestrel::model::KernelDefs;
use kestrel::verify::{self, Checks};

/// Dense 0×1 and 1×1 patterns in CasADi's compact form.
static EMPTY: [CasadiInt; 3] = [0, 1, 1];
static SCALAR: [CasadiInt; 3] = [1, 1, 1];

unsafe extern "C" fn eval(_: *const *const f64, _: *mut *mut f64, _: *mut CasadiInt, _: *mut f64, _: c_int) -> c_int {
    0
}
unsafe extern "C" fn work(_: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt, _: *mut CasadiInt) -> c_int {
    0 // The runtime's zeros are the sizes: no workspace.
}
unsafe extern "C" fn one() -> CasadiInt {
    1
}
unsafe extern "C" fn three() -> CasadiInt {
    3
}
unsafe extern "C" fn four() -> CasadiInt {
    4
}
/// Inputs `(x, u, p[, h])`: `u` and `h` are scalars.
unsafe extern "C" fn sparsity_in(i: CasadiInt) -> *const CasadiInt {
    if i == 1 || i == 3 { SCALAR.as_ptr() } else { EMPTY.as_ptr() }
}
unsafe extern "C" fn sparsity_out(_: CasadiInt) -> *const CasadiInt {
    EMPTY.as_ptr()
}

const fn port(name: &'static str, rows: usize) -> PortShape {
    PortShape { name, rows, cols: 1 }
}
const INPUTS: [PortShape; 4] = [port("x", 0), port("u", 1), port("p", 0), port("h", 1)];
const OUTPUT: [PortShape; 1] = [port("f", 0)];
const OUTPUTS: [PortShape; 3] = [port("f", 0), port("a", 0), port("b", 0)];

const fn def(symbol: &'static str, inputs: &'static [PortShape], outputs: &'static [PortShape]) -> FunctionDef {
    let n_in = if inputs.len() == 3 { three } else { four };
    let n_out = if outputs.len() == 1 { one } else { three };
    // SAFETY: the functions above follow CasADi's ABI for these shapes:
    // `eval` touches no pointer (every output is empty), `work` asks for no
    // workspace, and every sparsity is a complete static pattern.
    unsafe { FunctionDef::new(symbol, eval, work, n_in, n_out, sparsity_in, sparsity_out, inputs, outputs) }
}

struct Stateless;

impl Model<0, 1, 0> for Stateless {
    const NAME: &'static str = "stateless";
    const STATE_NAMES: [&'static str; 0] = [];
    const INPUT_NAMES: [&'static str; 1] = ["u"];
    const PARAMETER_NAMES: [&'static str; 0] = [];
    const DEFAULT_PARAMETERS: [f64; 0] = [];
    const SOURCE_SHA256: &'static str = "";
    const KERNELS: KernelDefs = KernelDefs {
        ode: def("stateless_ode", INPUTS.split_at(3).0, &OUTPUT),
        ode_jac: def("stateless_ode_jac", INPUTS.split_at(3).0, &OUTPUTS),
        rk4: def("stateless_rk4", &INPUTS, &OUTPUT),
        rk4_sens: def("stateless_rk4_sens", &INPUTS, &OUTPUTS),
    };
}

#[test]
fn a_model_without_states_is_an_error_not_a_panic() {
    // No order points: with nothing to integrate that check would fail first.
    let checks = Checks { samples: 3, order_points: 0, ..Checks::new(0.1) };
    let err = checks.run::<Stateless, 0, 1, 0>(verify::around_defaults::<Stateless, 0, 1, 0>).unwrap_err();
    assert_eq!(err.check, "bad inputs", "{err}");
    assert!(err.detail.contains("at least one state"), "{err}");
}
