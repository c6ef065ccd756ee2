"""IPOPT's solution of the car's point-to-point OCP (tests/point_to_point.rs),
the reference the SQP's cold start must reach.

    python scripts/point_to_point_ipopt.py    # writes tests/data/point_to_point_ipopt.json

Needs kestrel-codegen (and the CasADi it pins; IPOPT ships with CasADi). The
OCP is the one the test builds: multiple shooting with one RK4 step per
interval (kestrel-codegen's own `rk4_step`), stage terms h ½‖[x; u] − yref‖²_W,
the terminal term ½‖x_N − yref_e‖²_We, bounds on both inputs and on the speed
at stages 1..N, x_0 fixed.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import casadi as ca
from kestrel_codegen.emit import rk4_step

HERE = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("car_model", HERE / "models" / "car.py")
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
MODEL = module.MODEL

PROBLEM = {
    "N": 30,
    "step": 0.1,
    "x0": [0.0, 0.0, 0.0, 0.0],
    "target": [10.0, 5.0, 0.0, 0.0],
    "W_diag": [1.0, 1.0, 0.1, 0.1, 0.1, 0.1],
    "W_e_diag": [100.0, 100.0, 10.0, 10.0],
    "lbu": [-2.0, -0.4],
    "ubu": [2.0, 0.4],
    "speed_bounds": [0.0, 4.0],
}


def main() -> int:
    x, u, p = MODEL.x.vec, MODEL.u.vec, MODEL.p.vec
    nx, nu = x.shape[0], u.shape[0]
    n, h = PROBLEM["N"], PROBLEM["step"]
    params = MODEL.parameter_defaults
    f = ca.Function("f", [x, u, p], [MODEL.f])
    hs = ca.SX.sym("h")
    F = ca.Function("F", [x, u, p, hs], [rk4_step(f, x, u, p, hs)])
    W, W_e = ca.diag(ca.DM(PROBLEM["W_diag"])), ca.diag(ca.DM(PROBLEM["W_e_diag"]))
    yref = ca.DM(PROBLEM["target"] + [0.0, 0.0])
    yref_e = ca.DM(PROBLEM["target"])
    X = ca.MX.sym("X", nx, n + 1)
    U = ca.MX.sym("U", nu, n)
    J, g = 0, [X[:, 0] - ca.DM(PROBLEM["x0"])]
    for k in range(n):
        r = ca.vertcat(X[:, k], U[:, k]) - yref
        J += h * 0.5 * ca.mtimes([r.T, W, r])
        g.append(F(X[:, k], U[:, k], params, h) - X[:, k + 1])
    r_e = X[:, n] - yref_e
    J += 0.5 * ca.mtimes([r_e.T, W_e, r_e])
    inf = float("inf")
    lbx = [[-inf] * nx for _ in range(n + 1)]
    ubx = [[inf] * nx for _ in range(n + 1)]
    for k in range(1, n + 1):
        lbx[k][3], ubx[k][3] = PROBLEM["speed_bounds"]
    # Column-major vec(X): node by node.
    lbw = [v for node in lbx for v in node] + PROBLEM["lbu"] * n
    ubw = [v for node in ubx for v in node] + PROBLEM["ubu"] * n
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": J, "g": ca.vertcat(*g)}
    # No bound relaxation (IPOPT relaxes bounds by 1e-8 by default), so the
    # solution is that of the problem as stated.
    options = {"ipopt.tol": 1e-12, "ipopt.bound_relax_factor": 0.0, "ipopt.print_level": 0, "print_time": False}
    solver = ca.nlpsol("s", "ipopt", nlp, options)
    guess = ca.vertcat(ca.repmat(ca.DM(PROBLEM["x0"]), n + 1, 1), ca.DM.zeros(nu * n))
    sol = solver(x0=guess, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
    stats = solver.stats()
    if not stats["success"]:
        raise SystemExit(f"IPOPT did not converge: {stats['return_status']}")
    w = sol["x"].full().ravel()
    out = {
        **PROBLEM,
        "parameters": params,
        "X": w[: nx * (n + 1)].reshape(n + 1, nx).tolist(),
        "U": w[nx * (n + 1) :].reshape(n, nu).tolist(),
        "cost": float(sol["f"]),
        "solver": {"name": "ipopt", "casadi": ca.__version__, "tol": 1e-12, "iterations": stats["iter_count"]},
    }
    path = HERE / "tests" / "data" / "point_to_point_ipopt.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{path.relative_to(HERE)}: cost {out['cost']:.12g} after {stats['iter_count']} IPOPT iterations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
