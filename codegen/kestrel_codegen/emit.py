"""Emit the C kernels and the manifest of one model.

Per model, one C file with four CasADi functions, all taking (x, u, p[, h]):

    <m>_ode       x' = f(x, u, p)
    <m>_ode_jac   f, df/dx, df/du
    <m>_rk4       x+ = F(x, u, p, h): one classic RK4 step of length h
    <m>_rk4_sens  x+, dx+/dx, dx+/du by forward AD through the four stages

and, for a model with path constraints, a fifth:

    <m>_h_jac     h, dh/dx, dh/du of the rows declared with `Model.constraint`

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
    functions = [ode, ode_jac, rk4, rk4_sens]
    if model.constraints:
        h = ca.vertcat(*(c.expr for c in model.constraints))
        h_jac = ca.Function(
            f"{m}_h_jac",
            [x, u, p],
            [h, ca.densify(ca.jacobian(h, x)), ca.densify(ca.jacobian(h, u))],
            ["x", "u", "p"],
            ["h", "dhdx", "dhdu"],
            FUNCTION_OPTIONS,
        )
        functions.append(h_jac)
    return functions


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
    target = Path(out_dir) / model.name
    target.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator(f"{model.name}.c", CODEGEN_OPTIONS)
    for fn in functions:
        gen.add(fn)
    # CasADi writes <prefix><name>.c and .h; the prefix must end in a separator.
    gen.generate(str(target) + os.sep)

    manifest = {
        "schema": "kestrel-model/1",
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
            {"name": c.name, "lower": c.lower, "upper": c.upper, "terminal": c.terminal} for c in model.constraints
        ],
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
