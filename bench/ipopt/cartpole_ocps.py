"""IPOPT solutions of two cart-pole OCPs with the costs declared in
codegen/models/cartpole.py, as reference vectors for kestrel's SQP.

    python bench/ipopt/cartpole_ocps.py        # writes data/cartpole/*.json

Needs CasADi (the codegen's pinned version; IPOPT ships with it), e.g. the
venv of `pip install ./codegen`. The OCP is the one kestrel solves: multiple
shooting with one RK4 step per interval (the same `rk4_step` the code
generator emits), stage terms times the step, the terminal term not,
x_0 fixed, |force| <= force_max at every stage. The cost expressions are
taken from the model file itself, so both sides solve the same problem.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import casadi as ca

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "codegen"))
from kestrel_codegen.emit import rk4_step  # noqa: E402

spec = importlib.util.spec_from_file_location("cartpole_model", ROOT / "codegen" / "models" / "cartpole.py")
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
MODEL = module.MODEL

N, STEP, FORCE_MAX = 40, 0.05, 8.0
# Weights and references of the least-squares cost (y = [pos, sin, cos, vel, omega, force]).
W = [10.0, 10.0, 10.0, 0.1, 0.1, 0.01]
W_E = [50.0, 50.0, 50.0, 1.0, 1.0]
YREF = [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]  # upright
YREF_E = YREF[:5]

CASES = {
    # The general cost: take the energy out of a pole swinging at 115 degrees.
    "calm": {"x0": [0.3, 2.0, 0.0, 1.0]},
    # Nonlinear least squares: catch a pole 40 degrees from upright and balance it.
    "upright": {"x0": [0.0, 2.44, 0.0, -0.5]},
}


def solve(name: str, x0: list[float]) -> dict:
    x, u, p = MODEL.x.vec, MODEL.u.vec, MODEL.p.vec
    cost = next(c for c in MODEL.costs if c.name == name)
    f = ca.Function("f", [x, u, p], [MODEL.f])
    h = ca.SX.sym("h")
    F = ca.Function("F", [x, u, p, h], [rk4_step(f, x, u, p, h)])
    params = MODEL.parameter_defaults
    if cost.kind == "general":
        l = ca.Function("l", [x, u, p], [cost.stage])
        l_e = ca.Function("l_e", [x, p], [cost.terminal])
    else:
        y = ca.Function("y", [x, u, p], [cost.stage])
        y_e = ca.Function("y_e", [x, p], [cost.terminal])
        l = lambda xk, uk, pk: 0.5 * ca.sumsqr(ca.sqrt(ca.DM(W)) * (y(xk, uk, pk) - ca.DM(YREF)))  # noqa: E731
        l_e = lambda xk, pk: 0.5 * ca.sumsqr(ca.sqrt(ca.DM(W_E)) * (y_e(xk, pk) - ca.DM(YREF_E)))  # noqa: E731
    nx, nu = x.shape[0], u.shape[0]
    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    objective, g = 0, [X[:, 0] - ca.DM(x0)]
    for k in range(N):
        objective += STEP * l(X[:, k], U[:, k], params)
        g.append(F(X[:, k], U[:, k], params, STEP) - X[:, k + 1])
    objective += l_e(X[:, N], params)
    w = ca.vertcat(ca.vec(X), ca.vec(U))
    nlp = {"x": w, "f": objective, "g": ca.vertcat(*g)}
    # No bound relaxation (IPOPT relaxes bounds by 1e-8 by default), so the
    # solution is that of the problem as stated.
    options = {
        "ipopt.tol": 1e-12,
        "ipopt.acceptable_tol": 1e-12,
        "ipopt.bound_relax_factor": 0.0,
        "ipopt.print_level": 0,
        "print_time": False,
    }
    solver = ca.nlpsol("s", "ipopt", nlp, options)
    guess = ca.vertcat(ca.repmat(ca.DM(x0), N + 1, 1), ca.DM.zeros(nu * N))
    inf = float("inf")
    lbw = [-inf] * (nx * (N + 1)) + [-FORCE_MAX] * N
    ubw = [inf] * (nx * (N + 1)) + [FORCE_MAX] * N
    sol = solver(x0=guess, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
    stats = solver.stats()
    if not stats["success"]:
        raise SystemExit(f"{name}: IPOPT did not converge: {stats['return_status']}")
    wv = sol["x"].full().ravel()
    xs = wv[: nx * (N + 1)].reshape(N + 1, nx).tolist()
    us = wv[nx * (N + 1) :].reshape(N, nu).tolist()
    active = [k for k, uk in enumerate(us) if abs(abs(uk[0]) - FORCE_MAX) < 1e-6]
    out = {
        "cost_name": name,
        "kind": cost.kind,
        "N": N,
        "step": STEP,
        "force_max": FORCE_MAX,
        "parameters": params,
        "x0": x0,
        "X": xs,
        "U": us,
        "cost": float(sol["f"]),
        "active_force_bounds": active,
        "solver": {"name": "ipopt", "casadi": ca.__version__, "status": stats["return_status"], "iterations": stats["iter_count"], "tol": 1e-12},
    }
    if cost.kind == "least_squares":
        out.update({"W_diag": W, "W_e_diag": W_E, "yref": YREF, "yref_e": YREF_E})
    return out


def main() -> int:
    out_dir = ROOT / "data" / "cartpole"
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, case in CASES.items():
        result = solve(name, case["x0"])
        path = out_dir / f"{name}_ipopt.json"
        path.write_text(json.dumps(result, indent=1) + "\n")
        print(f"{path.relative_to(ROOT)}: cost {result['cost']:.12g}, {result['solver']['iterations']} IPOPT iterations, "
              f"force bound active at {len(result['active_force_bounds'])} stages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
