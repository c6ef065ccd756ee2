"""Reference solutions of the constrained benchmark OCP, solved with acados.

    bench/acados/run vectors [--out DIR]      # (re)writes data/benchmark/constrained-reference/*.json

The OCP is data/benchmark/constrained.toml on top of data/benchmark/quadrotor.toml,
built by acados_nmpc.constrain() (the same build the closed-loop comparison
flies). Each instance is an initial state and a reference window; acados SQP
(Gauss-Newton, see HESSIANS for the one exception; full steps;
partial-condensing HPIPM) converges it to 1e-10 in all four residuals. The file holds the instance in the format of
data/benchmark/reference/ (x0, yref, yref_e, X, U, cost, residuals, ...) and,
under `check`, everything recomputed here in numpy from X and U alone: the
objective of constrained.toml, the RK4 defect, the rotor thrusts, the slacks,
and which rows are active. The run stops with an error (and writes nothing)
if acados' own cost differs from the recomputed objective, which is what
would catch a mistake in the penalty mapping.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.dont_write_bytecode = True
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import acados_nmpc as A  # noqa: E402
import spec as S  # noqa: E402

NLP_TOL = 1e-10
QP_TOL = 1e-12
MAX_ITER = 500
# A row counts as active when it is within this distance of its bound (N for
# the rotor thrusts, m for the floor, the tilt row's own unit) or beyond it
# (soft rows). The files record how far the nearest inactive row is, so that a
# reader can see the classification is not a matter of this number.
ACTIVE_TOL = 1e-6
ROTOR_NAMES = ("rotor1", "rotor2", "rotor3", "rotor4")

# (name, trajectory, t0, perturbation of x0 from the reference at t0). dq is
# (axis, angle in degrees) applied on top of the reference attitude, w the
# body rates (rad/s).
CASES = [
    # nothing active: on the reference, far from every limit
    ("line_t0.50_nominal", "line", 0.5, {}),
    # the rotor rows: the saturated instance of data/benchmark/reference/
    ("circle_t0.50_saturated", "circle", 0.5,
     {"dr": [0.3, -0.3, -0.3], "dv": [0.0, 0.0, -1.0], "dq": [[1.0, 0.0, 0.0], 20.0], "w": [4.0, 0.0, 0.0]}),
    # the tilt row at its bound (no slack): 1.5 m to the side of the circle
    ("circle_t4.00_lateral", "circle", 4.0, {"dr": [0.0, 1.5, 0.0]}),
    # the tilt row violated (slack > 0): rolled 66 deg (beyond the limit) and
    # still rolling at 6 rad/s, which no torque can stop within one step
    ("lemniscate_t3.00_rolled", "lemniscate", 3.0, {"dq": [[1.0, 0.0, 0.0], 66.0], "w": [6.0, 0.0, 0.0]}),
    # the floor violated: 10 cm above it, falling at 2 m/s
    ("line_t0.00_falling", "line", 0.0, {"dr": [0.0, 0.0, 0.1], "dv": [0.0, 0.0, -2.0]}),
    # the floor violated at the end of the horizon too (the terminal row):
    # 7 m up, falling at 14 m/s, more than full thrust can stop within 1 s
    ("line_t0.50_plunging", "line", 0.5, {"dr": [0.0, 0.0, 7.0], "dv": [0.0, 0.0, -14.0]}),
]
# Hessian of the SQP per case. "gauss-newton" (the benchmark's) everywhere
# except where the tilt row is violated: there its multiplier (z_l + Z_l s
# >= 100) times the curvature of 1 - 2 (qx^2 + qy^2) dwarfs the least-squares
# weights on q, which Gauss-Newton leaves out, and full-step SQP cycles
# without converging (acados' and kestrel's alike). "tilt-curvature" adds
# the constraint term of the exact Hessian (acados EXACT with
# exact_hess_constr = 1, exact_hess_dyn = exact_hess_cost = 0). The solution
# (the KKT point) does not depend on the Hessian, only the path to it does.
HESSIANS = {"lemniscate_t3.00_rolled": "tilt-curvature"}
HESSIAN_OPTIONS = {
    "gauss-newton": {},
    "tilt-curvature": {"hessian_approx": "EXACT", "exact_hess_dyn": 0, "exact_hess_cost": 0,
                       "exact_hess_constr": 1},
}


def axis_angle(axis, deg) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    h = 0.5 * math.radians(deg)
    return np.r_[math.cos(h), math.sin(h) * a]


def qmul(p, q) -> np.ndarray:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw])


def window(spec: S.Spec, traj: S.Trajectory, t0: float):
    """yref (N x 17) at t0 + k step and yref_e (7) at t0 + N step."""
    N, h = spec.horizon, spec.step
    yref = np.zeros((N, S.NY))
    for k in range(N):
        r, v = traj(t0 + k * h)
        yref[k, 0:3], yref[k, 3:6], yref[k, 6:10] = r, v, traj.q_ref
        yref[k, S.NX:] = spec.u_hover
    r, _ = traj(t0 + N * h)
    return yref, np.r_[r, traj.q_ref]


def initial_state(traj: S.Trajectory, t0: float, pert: dict) -> np.ndarray:
    r, v = traj(t0)
    x0 = np.zeros(S.NX)
    x0[0:3] = r + np.asarray(pert.get("dr", np.zeros(3)), float)
    x0[3:6] = v + np.asarray(pert.get("dv", np.zeros(3)), float)
    dq = pert.get("dq")
    x0[6:10] = qmul(traj.q_ref, axis_angle(*dq)) if dq else traj.q_ref
    x0[10:13] = np.asarray(pert.get("w", np.zeros(3)), float)
    return x0


def rk4(spec: S.Spec, x, u) -> np.ndarray:
    f = lambda y: np.asarray(S.xdot(y, u, spec, lambda *a: np.array(a, float)))  # noqa: E731
    h = spec.step
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def objective(spec: S.Spec, cons: S.Constrained, X, U, yref, yref_e) -> dict:
    """constrained.toml's J, by parts: the LINEAR_LS terms (stage terms times
    the step) and the slack penalties of stages 1..N (not times the step), each
    slack being the smallest one that makes its row hold."""
    ls = 0.0
    for k in range(spec.horizon):
        e = np.r_[X[k], U[k]] - yref[k]
        ls += spec.step * 0.5 * float(e @ (spec.w_stage * e))
    e = X[-1][list(S.TERMINAL_ROWS)] - yref_e
    ls += 0.5 * float(e @ (spec.w_terminal * e))
    soft = 0.0
    for x in X[1:]:
        for s, l1, l2 in ((max(0.0, cons.tilt_cos - S.tilt(x)), cons.tilt_l1, cons.tilt_l2),
                          (max(0.0, cons.z_min - x[2]), cons.floor_l1, cons.floor_l2)):
            soft += l1 * s + 0.5 * l2 * s * s
    return {"least_squares": ls, "slack_penalties": soft, "total": ls + soft}


def activity(spec: S.Spec, cons: S.Constrained, X, U) -> dict:
    """Active rows [stage, row, side] (rotor rows on stages 0..N-1, tilt and
    floor on 1..N), the slacks of the soft rows and the distance of the
    nearest inactive row to its bound."""
    active, margin = [], math.inf
    for k, u in enumerate(U):
        for name, f in zip(ROTOR_NAMES, cons.inverse_mixer @ u):
            for side, gap in (("lower", f - 0.0), ("upper", cons.f_max - f)):
                if gap <= ACTIVE_TOL:
                    active.append([k, name, side])
                else:
                    margin = min(margin, gap)
    slacks = {"tilt": [0.0] * (spec.horizon + 1), "floor": [0.0] * (spec.horizon + 1)}
    for k in range(1, spec.horizon + 1):
        for name, gap in (("tilt", S.tilt(X[k]) - cons.tilt_cos), ("floor", X[k][2] - cons.z_min)):
            slacks[name][k] = max(0.0, -gap)
            if gap <= ACTIVE_TOL:
                active.append([k, name, "lower"])
            else:
                margin = min(margin, gap)
    return {"active_rows": active, "inactive_margin": margin, "slacks": slacks,
            "largest_slack": max(max(v) for v in slacks.values())}


def solve_case(solver: A.Solver, spec: S.Spec, cons: S.Constrained, case) -> dict:
    name, traj_name, t0, pert = case
    traj = S.Trajectory(traj_name, spec)
    N = spec.horizon
    x0 = initial_state(traj, t0, pert)
    yref, yref_e = window(spec, traj, t0)
    s = solver.s
    s.reset()
    A.disable_stage0_tilt(s)
    # Cold start as kestrel's tests do it: hover at the initial position, level.
    guess = np.zeros(S.NX)
    guess[0:3], guess[6] = x0[0:3], 1.0
    for k in range(N + 1):
        s.set(k, "x", guess)
    for k in range(N):
        s.set(k, "u", spec.u_hover)
        s.set(k, "yref", yref[k])
    s.set(N, "yref", yref_e)
    s.constraints_set(0, "lbx", x0)
    s.constraints_set(0, "ubx", x0)
    status = s.solve()
    X = np.array([s.get(k, "x") for k in range(N + 1)])
    U = np.array([s.get(k, "u") for k in range(N)])
    res = np.asarray(s.get_residuals(recompute=True), float)
    sqp_iter = int(np.ravel(s.get_stats("sqp_iter"))[0])
    J = objective(spec, cons, X, U, yref, yref_e)
    acados_cost = float(s.get_cost())
    act = activity(spec, cons, X, U)
    # acados' own slacks at stages 1..N: order [floor, tilt] (lower side)
    sl = {"floor": [0.0], "tilt": [0.0]}
    for k in range(1, N + 1):
        v = np.asarray(s.get(k, "sl"), float)
        sl["floor"].append(float(v[0]))
        sl["tilt"].append(float(v[1]))
    slack_diff = max(abs(a - b) for key in sl for a, b in zip(sl[key], act["slacks"][key]))
    defect = max(float(np.abs(rk4(spec, X[k], U[k]) - X[k + 1]).max()) for k in range(N))
    thrusts = np.array([cons.inverse_mixer @ u for u in U])
    problems = []
    if status != 0:
        problems.append(f"acados status {status} after {sqp_iter} iterations, residuals {res}")
    if abs(acados_cost - J["total"]) > 1e-9 * max(1.0, abs(J["total"])):
        problems.append(f"acados get_cost() {acados_cost!r} != recomputed objective {J['total']!r}: "
                        "the penalty mapping does not reproduce constrained.toml's objective")
    if slack_diff > 1e-8:
        problems.append(f"acados' slacks differ from the recomputed ones by {slack_diff:.2e}")
    if defect > 1e-9 or thrusts.min() < -1e-9 or thrusts.max() > cons.f_max + 1e-9:
        problems.append(f"RK4 defect {defect:.1e}, thrusts in [{thrusts.min()}, {thrusts.max()}]")
    if problems:
        raise SystemExit(f"{name}: " + "; ".join(problems))
    print(f"{name}: status {status}, {sqp_iter} SQP iterations, max residual {res.max():.1e}, cost "
          f"{J['total']:.10g} (slack penalties {J['slack_penalties']:.4g}), largest slack "
          f"{act['largest_slack']:.3e}, {len(act['active_rows'])} active rows "
          f"({', '.join(sorted({r[1] for r in act['active_rows']})) or 'none'}), nearest inactive row "
          f"{act['inactive_margin']:.1e} from its bound", file=sys.stderr)
    tolist = lambda a: [[float(v) for v in row] for row in a]  # noqa: E731
    return {
        "name": name,
        "ocp": "constrained",
        "source": {"trajectory": traj_name, "t0": t0, "x0_perturbation": pert,
                   "initial_guess": "every node hover at x0's position, level; u = hover thrust"},
        "x0": [float(v) for v in x0],
        "yref": tolist(yref),
        "yref_e": [float(v) for v in yref_e],
        "X": tolist(X),
        "U": tolist(U),
        "cost": J["total"],
        "kkt_residual": float(res.max()),
        "residuals": {"stat": float(res[0]), "eq": float(res[1]), "ineq": float(res[2]), "comp": float(res[3])},
        "largest_soft_violation": act["largest_slack"],
        "cost_convention": ("sum_{k<N} step*0.5*||[x_k;u_k]-yref_k||^2_W + 0.5*||[r_N;q_N]-yref_e||^2_We"
                            " + sum_{k=1..N} sum_{soft rows} (z_l s + 0.5 Z_l s^2), slack terms not times step"),
        "W_diag": [float(v) for v in spec.w_stage],
        "W_e_diag": [float(v) for v in spec.w_terminal],
        "step": spec.step,
        "N": N,
        "solver": {"acados_status": int(status), "sqp_iter": sqp_iter, "nlp_tol": NLP_TOL, "qp_tol": QP_TOL,
                   "qp_solver": solver.variant.label, "acados_get_cost": acados_cost},
        "check": {
            "cost_recomputed_numpy": J["total"],
            "cost_least_squares": J["least_squares"],
            "cost_slack_penalties": J["slack_penalties"],
            "rk4_defect_max": defect,
            "rotor_thrust_min": float(thrusts.min()),
            "rotor_thrust_max": float(thrusts.max()),
            "f_max": cons.f_max,
            "tilt_cos": cons.tilt_cos,
            "z_min": cons.z_min,
            "active_tol": ACTIVE_TOL,
            "active_rows": act["active_rows"],
            "inactive_margin": act["inactive_margin"],
            "slacks": act["slacks"],
            "acados_slacks_max_abs_diff": slack_diff,
        },
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/acados/run vectors", description=__doc__.splitlines()[0])
    repo = HERE.parents[1]
    ap.add_argument("--spec", type=Path, default=repo / "data/benchmark/quadrotor.toml")
    ap.add_argument("--constrained", type=Path, default=repo / "data/benchmark/constrained.toml")
    ap.add_argument("--work", type=Path, default=HERE / ".work")
    ap.add_argument("--out", type=Path, default=repo / "data/benchmark/constrained-reference")
    ap.add_argument("--only", help="case names, comma-separated (default all)")
    args = ap.parse_args(argv)
    spec = S.load(args.spec)
    cons = S.load_constrained(args.constrained, spec)
    build_root = args.work.resolve() / "build"
    build_root.mkdir(parents=True, exist_ok=True)
    variant = A.Variant("PARTIAL_CONDENSING_HPIPM", spec.horizon, "BALANCE")
    options = {"tol": NLP_TOL, "qp_tol": QP_TOL, "nlp_solver_max_iter": MAX_ITER, "qp_solver_iter_max": 200}
    solvers: dict[str, A.Solver] = {}
    cases = [c for c in CASES if not args.only or c[0] in args.only.split(",")]
    out = []
    for case in cases:
        hessian = HESSIANS.get(case[0], "gauss-newton")
        if hessian not in solvers:
            solvers[hessian] = A.Solver(spec, "sqp", variant, build_root, cons,
                                        {**options, **HESSIAN_OPTIONS[hessian]},
                                        tag=f"vectors_{hessian.replace('-', '_')}_")
        d = solve_case(solvers[hessian], spec, cons, case)
        d["solver"]["hessian"] = hessian
        out.append(d)
    args.out.mkdir(parents=True, exist_ok=True)
    for d in out:
        (args.out / f"{d['name']}.json").write_text(json.dumps(d, indent=1) + "\n")
    print(f"wrote {len(out)} files to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
