"""Emit the C kernels and the manifest of one model.

Per model, one C file with six CasADi functions, all taking (x, u, p[, h]):

    <m>_ode       x' = f(x, u, p)
    <m>_ode_jac   f, df/dx, df/du
    <m>_rk4       x+ = F(x, u, p, h): one classic RK4 step of length h
    <m>_rk4_sens  x+, dx+/dx, dx+/du by forward AD through the four stages
    <m>_rk4_psens x+, dx+/dp (NX x NP): the step's parameter sensitivity, for
                  estimators that treat parameters as unknowns

    <m>_rk4_hess  the Hessian of lamᵀ F(x, u, p, h) in w = (x, u), by AD
                  through the four stages (input lam after h), for the exact
                  Hessian of the SQP

for a model with nonlinear path constraints, two more:

    <m>_h_jac     h, dh/dx, dh/du of the rows declared with `Model.constraint`
                  that are not linear (see `linear_rows`)
    <m>_h_hess    the Hessian of muᵀ h in w (input mu after p)

and per declared cost `c` (see `Model.least_squares`, `Model.general_cost`):

    <m>_cost_c_y_jac, <m>_cost_c_y_hess      a nonlinear residual: y, dy/dx,
                                             dy/du; the Hessian of vᵀ y in w
    <m>_cost_c_y_e_jac, <m>_cost_c_y_e_hess  the same of the terminal y_e(x, p)
    <m>_cost_c_l, <m>_cost_c_l_e             a general cost: l, its gradient and
                                             Hessian (in w; in x at the end)

A residual linear in (x, u) has no kernels: the manifest carries its
constant matrices Vx, Vu (Vx_e), column-major; so does a linear
constraint row (its C and D rows).

Per-stage kernels only: the horizon loop stays in the Rust runtime, so the
generated code does not grow with N. Jacobians are densified: CasADi's dense
layout is column-major, as nalgebra's.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Sequence

import casadi as ca

from .model import Model

# Pinned ABI: the Rust side declares i64 / f64 and checks the manifest says so.
CODEGEN_OPTIONS = {
    "with_header": True,
    "casadi_int": "long long int",
    "casadi_real": "double",
}
# Common-subexpression elimination on every function (CasADi >= 3.6).
FUNCTION_OPTIONS = {"cse": True}
# This package's directory: its *.py are hashed into every manifest.
PACKAGE = Path(__file__).resolve().parent


def rk4_step(f: ca.Function, x: ca.SX, u: ca.SX, p: ca.SX, h: ca.SX) -> ca.SX:
    """Classic four-stage Runge-Kutta step (no re-normalisation of anything)."""
    k1 = f(x, u, p)
    k2 = f(x + h / 2 * k1, u, p)
    k3 = f(x + h / 2 * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def kernels(model: Model) -> list[ca.Function]:
    """The CasADi functions emitted for `model`, in manifest order."""
    x, u, p = model.x.vec, model.u.vec, model.p.vec
    h = ca.SX.sym("h")
    m = model.name
    f = model.f
    ode = ca.Function(f"{m}_ode", [x, u, p], [f], ["x", "u", "p"], ["xdot"], FUNCTION_OPTIONS)
    ode_jac = ca.Function(
        f"{m}_ode_jac",
        [x, u, p],
        [f, ca.densify(ca.jacobian(f, x)), ca.densify(ca.jacobian(f, u))],
        ["x", "u", "p"],
        ["xdot", "dfdx", "dfdu"],
        FUNCTION_OPTIONS,
    )
    x_next = rk4_step(ode, x, u, p, h)
    rk4 = ca.Function(f"{m}_rk4", [x, u, p, h], [x_next], ["x", "u", "p", "h"], ["x_next"], FUNCTION_OPTIONS)
    rk4_sens = ca.Function(
        f"{m}_rk4_sens",
        [x, u, p, h],
        [x_next, ca.densify(ca.jacobian(x_next, x)), ca.densify(ca.jacobian(x_next, u))],
        ["x", "u", "p", "h"],
        ["x_next", "a", "b"],
        FUNCTION_OPTIONS,
    )
    rk4_psens = ca.Function(
        f"{m}_rk4_psens",
        [x, u, p, h],
        [x_next, ca.densify(ca.jacobian(x_next, p))],
        ["x", "u", "p", "h"],
        ["x_next", "dxdp"],
        FUNCTION_OPTIONS,
    )
    w = ca.vertcat(x, u)
    lam = ca.SX.sym("lam", x.shape[0])
    rk4_hess = ca.Function(
        f"{m}_rk4_hess",
        [x, u, p, h, lam],
        [_hessian(ca.dot(lam, x_next), w)],
        ["x", "u", "p", "h", "lam"],
        ["hess"],
        FUNCTION_OPTIONS,
    )
    functions = [ode, ode_jac, rk4, rk4_sens, rk4_hess, rk4_psens]
    linear = linear_rows(model)
    nonlinear = [c for c in model.constraints if c.name not in linear]
    if nonlinear:
        h = ca.vertcat(*(c.expr for c in nonlinear))
        h_jac = ca.Function(
            f"{m}_h_jac",
            [x, u, p],
            [h, ca.densify(ca.jacobian(h, x)), ca.densify(ca.jacobian(h, u))],
            ["x", "u", "p"],
            ["h", "dhdx", "dhdu"],
            FUNCTION_OPTIONS,
        )
        mu = ca.SX.sym("mu", h.shape[0])
        h_hess = ca.Function(
            f"{m}_h_hess", [x, u, p, mu], [_hessian(ca.dot(mu, h), w)], ["x", "u", "p", "mu"], ["hess"], FUNCTION_OPTIONS
        )
        functions += [h_jac, h_hess]
    for cost in model.costs:
        functions += _cost_kernels(model, cost)
    return functions


def _hessian(scalar: ca.SX, w: ca.SX) -> ca.SX:
    return ca.densify(ca.hessian(scalar, w)[0])


def linear_map(y: ca.SX, w: ca.SX, everything: ca.SX):
    """The constant Jacobian of `y` in `w` if ``y = J w`` exactly, else None."""
    jac = ca.jacobian(y, w)
    if ca.depends_on(jac, everything):
        return None
    at_origin = ca.substitute(y, w, ca.SX.zeros(w.shape[0]))
    if ca.depends_on(at_origin, everything) or ca.norm_inf(ca.evalf(at_origin)) != 0:
        return None
    return ca.DM(ca.evalf(ca.densify(jac)))


def linear_rows(model: Model) -> dict:
    """The constraint rows emitted as constant ``C``, ``D`` rows: name -> (c, d).

    A row qualifies when ``h = c x + d u`` exactly (`linear_map`: constant
    Jacobian, no parameter in it, zero at the origin) and it is not terminal
    (the terminal stage has no linear rows). The others get kernels.
    """
    x, u, p = model.x.vec, model.u.vec, model.p.vec
    nx = x.shape[0]
    rows = {}
    for c in model.constraints:
        jac = None if c.terminal else linear_map(c.expr, ca.vertcat(x, u), ca.vertcat(x, u, p))
        if jac is not None:
            values = [float(v) for v in jac.full().ravel()]
            rows[c.name] = (values[:nx], values[nx:])
    return rows


def _cost_kernels(model: Model, cost) -> list[ca.Function]:
    x, u, p = model.x.vec, model.u.vec, model.p.vec
    w, everything = ca.vertcat(x, u), ca.vertcat(x, u, p)
    prefix = f"{model.name}_cost_{cost.name}"
    out = []
    if cost.kind == "general":
        l = cost.stage
        out.append(
            ca.Function(
                f"{prefix}_l",
                [x, u, p],
                [l, ca.densify(ca.gradient(l, x)), ca.densify(ca.gradient(l, u)), _hessian(l, w)],
                ["x", "u", "p"],
                ["l", "dldx", "dldu", "hess"],
                FUNCTION_OPTIONS,
            )
        )
        if cost.terminal is not None:
            l_e = cost.terminal
            out.append(
                ca.Function(
                    f"{prefix}_l_e",
                    [x, p],
                    [l_e, ca.densify(ca.gradient(l_e, x)), _hessian(l_e, x)],
                    ["x", "p"],
                    ["l", "dldx", "hess"],
                    FUNCTION_OPTIONS,
                )
            )
        return out
    y, y_e = cost.stage, cost.terminal
    if linear_map(y, w, everything) is None:
        v = ca.SX.sym("v", y.shape[0])
        out.append(
            ca.Function(
                f"{prefix}_y_jac",
                [x, u, p],
                [y, ca.densify(ca.jacobian(y, x)), ca.densify(ca.jacobian(y, u))],
                ["x", "u", "p"],
                ["y", "dydx", "dydu"],
                FUNCTION_OPTIONS,
            )
        )
        out.append(
            ca.Function(
                f"{prefix}_y_hess", [x, u, p, v], [_hessian(ca.dot(v, y), w)], ["x", "u", "p", "v"], ["hess"], FUNCTION_OPTIONS
            )
        )
    if y_e is not None and linear_map(y_e, x, ca.vertcat(x, p)) is None:
        v = ca.SX.sym("v", y_e.shape[0])
        out.append(
            ca.Function(
                f"{prefix}_y_e_jac", [x, p], [y_e, ca.densify(ca.jacobian(y_e, x))], ["x", "p"], ["y", "dydx"], FUNCTION_OPTIONS
            )
        )
        out.append(
            ca.Function(
                f"{prefix}_y_e_hess", [x, p, v], [_hessian(ca.dot(v, y_e), x)], ["x", "p", "v"], ["hess"], FUNCTION_OPTIONS
            )
        )
    return out


def _cost_entry(model: Model, cost) -> dict:
    """The manifest entry of one cost; matrices column-major."""
    x, u, p = model.x.vec, model.u.vec, model.p.vec
    nx = x.shape[0]
    entry = {"name": cost.name, "kind": cost.kind, "terminal": cost.terminal is not None}
    if cost.kind == "general":
        return {**entry, "ny": 0, "ny_e": 0, "outputs": [], "outputs_e": [], "vx": None, "vu": None, "vx_e": None}
    jac = linear_map(cost.stage, ca.vertcat(x, u), ca.vertcat(x, u, p))
    jac_e = None if cost.terminal is None else linear_map(cost.terminal, x, ca.vertcat(x, p))
    columns = lambda m: [float(v) for v in m.T.full().ravel()]  # noqa: E731
    return {
        **entry,
        "ny": cost.stage.shape[0],
        "ny_e": 0 if cost.terminal is None else cost.terminal.shape[0],
        "outputs": cost.outputs,
        "outputs_e": cost.outputs_e,
        "vx": None if jac is None else columns(jac[:, :nx]),
        "vu": None if jac is None else columns(jac[:, nx:]),
        "vx_e": None if jac_e is None else columns(jac_e),
    }


def _bound_entry(b) -> dict:
    return {"name": b.name, "lower": b.lower, "upper": b.upper, "soft": b.soft}


def _ports(fn: ca.Function, inputs: bool) -> list[dict]:
    count = fn.n_in() if inputs else fn.n_out()
    name = fn.name_in if inputs else fn.name_out
    sparsity = fn.sparsity_in if inputs else fn.sparsity_out
    ports = []
    for i in range(count):
        sp = sparsity(i)
        if not sp.is_dense():
            raise ValueError(f"{fn.name()}: port {name(i)} is sparse; kestrel emits dense ports only")
        ports.append({"name": name(i), "rows": sp.size1(), "cols": sp.size2()})
    return ports


def source_hash(model_file: Path, sources: Sequence[Path] = ()) -> str:
    """sha256 over everything that produced a model, independent of where it lives.

    Each file is hashed under a name: this package's ``*.py`` as
    ``kestrel_codegen/<file name>`` (the same from a pip-installed copy and from
    the source tree), `model_file` and `sources` by their path relative to the
    model file's directory (posix separators). Files are taken in name order.
    """
    base = Path(model_file).resolve().parent
    named = [(f"kestrel_codegen/{path.name}", path) for path in PACKAGE.glob("*.py")]
    for path in (Path(p).resolve() for p in [model_file, *sources]):
        named.append((os.path.relpath(path, base).replace(os.sep, "/"), path))
    digest = hashlib.sha256()
    for name, path in sorted(named):
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def emit(model: Model, out_dir: Path, sources: Sequence[Path] = (), *, model_file: Path) -> Path:
    """Write ``out_dir/<name>/`` for `model`.

    `model_file` is the file that declares the model and `sources` the extra
    files it reads (not including `model_file`); all are hashed into the
    manifest, see `source_hash`.
    """
    functions = kernels(model)
    linear = linear_rows(model)
    target = Path(out_dir) / model.name
    target.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator(f"{model.name}.c", CODEGEN_OPTIONS)
    for fn in functions:
        gen.add(fn)
    # CasADi writes <prefix><name>.c and .h; the prefix must end in a separator.
    gen.generate(str(target) + os.sep)

    manifest = {
        "schema": "kestrel-model/2",
        "name": model.name,
        "doc": model.doc,
        "nx": len(model.x),
        "nu": len(model.u),
        "np": len(model.p),
        "states": model.x.names,
        "inputs": model.u.names,
        "parameters": [
            {"name": n, "default": v} for n, v in zip(model.p.names, model.parameter_defaults)
        ],
        "constraints": [
            {
                "name": c.name,
                "lower": c.lower,
                "upper": c.upper,
                "terminal": c.terminal,
                "initial": c.initial,
                "soft": c.soft,
                "c": linear[c.name][0] if c.name in linear else None,
                "d": linear[c.name][1] if c.name in linear else None,
            }
            for c in model.constraints
        ],
        "state_bounds": [_bound_entry(b) for b in model.state_bounds],
        "input_bounds": [_bound_entry(b) for b in model.input_bounds],
        "costs": [_cost_entry(model, c) for c in model.costs],
        "functions": [
            {
                "kind": fn.name()[len(model.name) + 1 :],
                "symbol": fn.name(),
                "inputs": _ports(fn, True),
                "outputs": _ports(fn, False),
            }
            for fn in functions
        ],
        "casadi_version": ca.__version__,
        "codegen_options": CODEGEN_OPTIONS,
        "function_options": FUNCTION_OPTIONS,
        "source_sha256": source_hash(model_file, sources),
    }
    (target / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return target
