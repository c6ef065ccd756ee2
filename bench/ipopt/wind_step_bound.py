"""How close can any controller keep the Crazyflie to its hover point when a
constant wind along +x steps on at t = 0?  A minimax OCP solved with IPOPT.

    python bench/ipopt/wind_step_bound.py             # table + .md + .png
    python bench/ipopt/wind_step_bound.py --models rotors --starts hover --fractions 1.9
    python bench/ipopt/wind_step_bound.py --report    # table + png from the cached runs

Needs CasADi (IPOPT ships with it), numpy and matplotlib.

The problem, for each wind fraction F (world force F m g along +x on m v'):

    minimise  S  (= s^2, the squared max position error)  + a tiny regulariser
    s.t.      x_0 = hover at rest at the origin (rotors at hover thrust),
              x_{k+1} = Phi(x_k, u_k)      full 13-state rigid body,
                                           RK4 with SUB substeps per interval,
              |r_k|^2 <= S                 at every node k = 1..N,
              terminal equilibrium at t_N: v = 0, w = 0, body z axis along
              (-F, 0, 1)/sqrt(1 + F^2) (and, with motor lag, rotor thrusts at
              the equilibrium value sqrt(1 + F^2) m g / 4),
              controls piecewise constant over DT.

The terminal equilibrium makes every feasible point an achievable result for
all time: from t_N the vehicle holds r_N with four equal rotor thrusts. So
the value of any local optimum is an upper bound on the true minimum (what
the best possible controller can do); it is not a proof of a lower bound
(the problem is nonconvex, see the multistart below).

Three input models:
    rotors  each rotor 0 <= F_i <= F_max through the "+" mixer of the toml
            (what the physics plant allows);
    box     fz in [0, 4 F_max], tx, ty in [-arm F_max, arm F_max],
            tz in [-2 (km/kf) F_max, 2 (km/kf) F_max] independently (the
            OCP's input box, what the RK4 plant allows);
    lag     rotors with a first-order motor lag (time constant LAG) on each
            rotor: the commands are limited, the thrusts are extra states.

Every optimum is re-simulated with RK4 at 0.25 ms (quaternion renormalised)
from its piecewise-constant controls; the table reports that simulation's
max |r| over continuous time, not only the node values.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
import time
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "data" / "benchmark" / "quadrotor.toml"
V = tomllib.loads(SPEC.read_text())["vehicle"]
M, ARM, G = V["mass"], V["arm"], V["gravity"]
IXX, IYY, IZZ = V["inertia"]
DRAG = V["km"] / V["kf"]  # m, yaw torque per newton of rotor thrust
T2W = V["thrust_to_weight"]
FMAX = T2W * M * G / 4.0
HOVER = 1.0 / T2W  # hover thrust per rotor, as a fraction of F_max

DT = 0.01  # s, control interval (the controller's period)
SUB = 4  # RK4 substeps per interval
HORIZON = 3.0  # s
N = round(HORIZON / DT)
LAG = 0.02  # s, motor time constant of the "lag" model
FRACTIONS = [1.5, 1.6, 1.7, 1.8, 1.9, 2.0]


def rigid_body(x, fz, tau, wind):
    """The toml's [model] (any q) plus the wind force F m g along +x."""
    v, q, w = x[3:6], x[6:10], x[10:13]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    b = ca.vertcat(2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx**2 + qy**2))
    acc = b * fz / M + ca.vertcat(wind * G, 0, -G)
    wx, wy, wz = w[0], w[1], w[2]
    omega = ca.vertcat(
        ca.horzcat(0, -wx, -wy, -wz),
        ca.horzcat(wx, 0, wz, -wy),
        ca.horzcat(wy, -wz, 0, wx),
        ca.horzcat(wz, wy, -wx, 0),
    )
    inertia = ca.vertcat(IXX, IYY, IZZ)
    wdot = (tau - ca.cross(w, inertia * w)) / inertia
    return ca.vertcat(v, acc, 0.5 * omega @ q, wdot)


def mix(f):
    """Rotor thrusts (N) to [fz, tx, ty, tz], the toml's "+" mixer."""
    return f[0] + f[1] + f[2] + f[3], ca.vertcat(ARM * (f[1] - f[3]), ARM * (f[2] - f[0]), DRAG * (f[0] - f[1] + f[2] - f[3]))


class Model:
    """One input model: state size, control bounds, the interval map."""

    def __init__(self, kind: str, sub: int | None = None, dt: float | None = None):
        # The module's DT / SUB at call time (--check changes them).
        sub, dt = sub or SUB, dt or DT
        self.kind = kind
        self.nx = 17 if kind == "lag" else 13
        self.nu = 4
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        wind = ca.SX.sym("wind")
        if kind == "box":
            # Scaled: fz / (4 F_max) in [0, 1], torques over their limits in [-1, 1].
            fz, tau = 4 * FMAX * u[0], ca.vertcat(ARM * FMAX * u[1], ARM * FMAX * u[2], 2 * DRAG * FMAX * u[3])
            self.lbu, self.ubu = [0.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, 1.0]
            self.u_hover = [1.0 / T2W, 0.0, 0.0, 0.0]
            xdot = rigid_body(x, fz, tau, wind)
        elif kind == "rotors":
            fz, tau = mix(FMAX * u)
            self.lbu, self.ubu = [0.0] * 4, [1.0] * 4
            self.u_hover = [HOVER] * 4
            xdot = rigid_body(x, fz, tau, wind)
        elif kind == "lag":
            thrust = x[13:17]
            fz, tau = mix(FMAX * thrust)
            self.lbu, self.ubu = [0.0] * 4, [1.0] * 4
            self.u_hover = [HOVER] * 4
            xdot = ca.vertcat(rigid_body(x[:13], fz, tau, wind), (u - thrust) / LAG)
        else:
            raise ValueError(kind)
        f = ca.Function("f", [x, u, wind], [xdot])
        h = dt / sub
        xe = x
        for _ in range(sub):
            k1 = f(xe, u, wind)
            k2 = f(xe + h / 2 * k1, u, wind)
            k3 = f(xe + h / 2 * k2, u, wind)
            k4 = f(xe + h * k3, u, wind)
            xe = xe + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.f = f
        self.phi = ca.Function("phi", [x, u, wind], [xe])
        self.x0 = [0.0] * 6 + [1.0, 0.0, 0.0, 0.0] + [0.0] * 3 + ([HOVER] * 4 if kind == "lag" else [])


def build_solver(model: Model, n: int, terminal: bool = True):
    nx, nu = model.nx, model.nu
    X = ca.MX.sym("X", nx, n + 1)
    U = ca.MX.sym("U", nu, n)
    S = ca.MX.sym("S")
    wind = ca.MX.sym("wind")
    nxt = model.phi.map(n)(X[:, :n], U, ca.repmat(wind, 1, n))
    g, lbg, ubg = [X[:, 0] - ca.DM(model.x0), ca.vec(X[:, 1:] - nxt)], [0.0] * (nx * (n + 1)), [0.0] * (nx * (n + 1))
    r2 = ca.sum1(X[0:3, 1:] ** 2)
    g.append(ca.vec(r2) - S)
    lbg += [-ca.inf] * n
    ubg += [0.0] * n
    if terminal:
        xn = X[:, n]
        q = xn[6:10]
        bx = 2 * (q[1] * q[3] + q[0] * q[2])
        by = 2 * (q[2] * q[3] - q[0] * q[1])
        g += [xn[3:6], xn[10:13], bx + wind / ca.sqrt(1 + wind**2), by]
        lbg += [0.0] * 8
        ubg += [0.0] * 8
        if model.kind == "lag":
            g.append(xn[13:17] - ca.sqrt(1 + wind**2) / T2W)
            lbg += [0.0] * 4
            ubg += [0.0] * 4
    # A tiny smoothness term picks one trajectory among the many that reach
    # the same max error; 1e-6 of it against S ~ 0.2 does not move S visibly.
    du = U[:, 1:] - U[:, :-1]
    objective = S + 1e-6 * ca.sumsqr(du) / n
    w = ca.vertcat(ca.vec(X), ca.vec(U), S)
    nlp = {"x": w, "f": objective, "g": ca.vertcat(*g), "p": wind}
    options = {
        "ipopt.tol": 1e-9,
        "ipopt.acceptable_tol": 1e-6,
        "ipopt.max_iter": 3000,
        "ipopt.print_level": 0,
        "print_time": False,
        # SX graph: several times faster per iteration than the MX map.
        "expand": True,
    }
    solver = ca.nlpsol("minimax", "ipopt", nlp, options)
    inf = float("inf")
    lbw = [-inf] * (nx * (n + 1)) + model.lbu * n + [0.0]
    ubw = [inf] * (nx * (n + 1)) + model.ubu * n + [inf]
    return solver, lbw, ubw, np.array(lbg), np.array(ubg)


def quat_about_y(angle):
    return [math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]


def guess_hover(model: Model, n: int):
    X = np.tile(np.array(model.x0), (n + 1, 1))
    U = np.tile(np.array(model.u_hover), (n, 1))
    return X, U, 0.25


def guess_tilted(model: Model, n: int, wind: float, t_tilt: float, drop: float = 0.0, yaw: float = 0.0):
    """Attitude ramps to the equilibrium tilt over t_tilt; position drifts to
    (0.3, 0, -drop) and back; controls at equilibrium (not consistent, only a
    starting point for multiple shooting)."""
    X, U, _ = guess_hover(model, n)
    tilt = -math.atan(wind)  # about y, negative: thrust leans to -x
    t = np.arange(n + 1) * DT
    ramp = np.clip(t / t_tilt, 0, 1)
    bump = np.sin(np.pi * np.clip(t / 1.5, 0, 1))
    for k in range(n + 1):
        qt = quat_about_y(tilt * ramp[k])
        # body yawed first (e.g. 45 deg: an "x" frame), then tilted about world y: q = q_tilt * q_yaw
        cy, sy = math.cos(yaw * ramp[k] / 2), math.sin(yaw * ramp[k] / 2)
        X[k, 6:10] = [qt[0] * cy, qt[2] * sy, qt[2] * cy, qt[0] * sy]
        X[k, 0] = 0.3 * bump[k]
        X[k, 2] = -drop * bump[k]
    u_eq = math.sqrt(1 + wind**2) / T2W
    if model.kind == "box":
        U[:, 0] = u_eq
    else:
        U[:, :] = u_eq
    if model.kind == "lag":
        X[:, 13:17] = np.clip(np.outer(ramp, np.full(4, u_eq - HOVER)) + HOVER, 0, 1)
    return X, U, 0.2


def pack(X, U, S):
    return np.concatenate([X.ravel(), U.ravel(), [S]])


def unpack(model: Model, n: int, w):
    nx, nu = model.nx, model.nu
    X = w[: nx * (n + 1)].reshape(n + 1, nx)
    U = w[nx * (n + 1) : nx * (n + 1) + nu * n].reshape(n, nu)
    return X, U, w[-1]


def resimulate(model: Model, U, wind: float, fine_sub: int = 40):
    """RK4 at DT / fine_sub from x0 with the piecewise-constant U, q
    renormalised after every step; returns times and states."""
    fine = Model(model.kind, sub=1, dt=DT / fine_sub)
    step = fine.phi
    x = np.array(model.x0, dtype=float)
    ts, xs = [0.0], [x.copy()]
    for k, uk in enumerate(U):
        for j in range(fine_sub):
            x = np.array(step(x, uk, wind)).ravel()
            x[6:10] /= np.linalg.norm(x[6:10])
            ts.append((k + (j + 1) / fine_sub) * DT)
            xs.append(x.copy())
    return np.array(ts), np.array(xs)


def tilt_deg(xs):
    bz = 1 - 2 * (xs[:, 7] ** 2 + xs[:, 8] ** 2)
    return np.degrees(np.arccos(np.clip(bz, -1, 1)))


def solve_many(model: Model, fractions, starts, seeds_from=None, downward=False, prior=None, log=print):
    """Multistart for each F; returns {F: best result}."""
    solver, lbw, ubw, lbg, ubg = build_solver(model, N)
    best: dict[float, dict] = {}

    def run(F, w0, label):
        t0 = time.time()
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=F)
        st = solver.stats()
        w = sol["x"].full().ravel()
        X, U, S = unpack(model, N, w)
        g = sol["g"].full().ravel()
        viol = float(np.max(np.maximum(lbg - g, 0) + np.maximum(g - ubg, 0)))
        ok = st["success"] or (st["return_status"] == "Solved_To_Acceptable_Level")
        res = {"F": F, "label": label, "status": st["return_status"], "iters": st["iter_count"], "s": math.sqrt(max(S, 0)),
               "viol": viol, "X": X, "U": U, "w": w, "time": time.time() - t0, "ok": ok and viol < 1e-6}
        log(f"  {model.kind:6s} F={F:.2f} {label:22s} {res['status']:28s} it={res['iters']:4d} "
            f"s={res['s']:.4f} viol={viol:.1e} {res['time']:.1f}s")
        if res["ok"] and (F not in best or res["s"] < best[F]["s"]):
            best[F] = res
        return res

    for F in fractions:
        # Three starts: level hover; tilted into the wind in 0.15 s; the same
        # with the body yawed 45 deg (an "x" frame: the tilt then uses all
        # four rotors). An earlier run with two more (tilt in 0.3 s with a
        # 0.2 m drop, tilt in 0.08 s with a climb) found nothing better.
        all_starts = {
            "hover": lambda: ("hover", pack(*guess_hover(model, N))),
            "tilt": lambda: ("tilted 0.15 s", pack(*guess_tilted(model, N, F, 0.15))),
            "yaw": lambda: ("tilted 0.15 s, yaw 45", pack(*guess_tilted(model, N, F, 0.15, 0.0, math.pi / 4))),
        }
        guesses = [all_starts[k]() for k in starts]
        pool = {**(prior or {}), **best}  # earlier runs' optima count for continuation
        prev = [f for f in pool if f < F]
        if prev:
            guesses.append((f"continue from {max(prev):.2f}", pool[max(prev)]["w"]))
        if seeds_from and F in seeds_from:
            seed = seeds_from[F]
            X, U = seed["X"], seed["U"]
            if model.kind == "lag" and X.shape[1] == 13:
                # Thrust states: the rotor optimum's thrust, one interval late.
                X = np.hstack([X, np.vstack([np.full((1, 4), HOVER), U])])
            guesses.append((f"from {seed['kind']} optimum", pack(X, U, seed["s"] ** 2)))
        for label, w0 in guesses:
            run(F, w0, label)
    # Continuation downward too: a better optimum at F + 0.1 seeds F.
    for F in sorted(fractions, reverse=True) if downward else []:
        up = [f for f in best if f > F]
        if up and F in best:
            run(F, best[min(up)]["w"], f"continue from {min(up):.2f}")
    for F, res in best.items():
        ts, xs = resimulate(model, res["U"], F)
        r = np.linalg.norm(xs[:, 0:3], axis=1)
        res["sim_max"] = float(r.max())
        res["t_max"] = float(ts[r.argmax()])
        res["ts"], res["xs"] = ts, xs
        res["tilt_max"] = float(tilt_deg(xs).max())
        res["z_min"] = float(xs[:, 2].min())
        res["x_max"] = float(xs[:, 0].max())
        res["kind"] = model.kind
    return best


def check(F: float, which, log=print) -> None:
    """Is the rotor-limit value at F an artefact of the grid, the horizon or
    the guesses?  Re-solve with DT = 5 ms, with a 4 s horizon, and from
    randomly perturbed hover guesses."""
    global DT, N
    base_dt, base_n = DT, N
    rng = np.random.default_rng(1)
    configs = {"random": ("DT 10 ms, 3 s", 0.01, 3.0), "dt5": ("DT 5 ms, 3 s", 0.005, 3.0), "h4": ("DT 10 ms, 4 s", 0.01, 4.0)}
    for label, dt, horizon in (configs[k] for k in which):
        DT, N = dt, round(horizon / dt)
        model = Model("rotors")
        solver, lbw, ubw, lbg, ubg = build_solver(model, N)
        guesses = [("hover", guess_hover(model, N))]
        if dt == 0.01 and horizon == 3.0:
            for i in range(4):
                X, U, S = guess_hover(model, N)
                U = np.clip(U + rng.normal(0, 0.3, U.shape), 0, 1)
                X[:, 0] = rng.uniform(-0.3, 0.6) * np.sin(np.pi * np.clip(np.arange(N + 1) * DT / rng.uniform(0.5, 2.0), 0, 1))
                guesses.append((f"random {i}", (X, U, S)))
        for gl, (X, U, S) in guesses:
            t0 = time.time()
            sol = solver(x0=pack(X, U, S), lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=F)
            st = solver.stats()
            Xs, Us, Ss = unpack(model, N, sol["x"].full().ravel())
            ts, xs = resimulate(model, Us, F, fine_sub=max(1, round(DT / 0.00025)))
            log(f"  check F={F:.2f} {label:14s} {gl:14s} {st['return_status']:28s} it={st['iter_count']:4d} "
                f"s={math.sqrt(max(Ss, 0)):.4f} resimulated max {np.linalg.norm(xs[:, :3], axis=1).max():.4f} {time.time() - t0:.0f}s")
    DT, N = base_dt, base_n


CACHE = Path("/tmp/wind_step_bound")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", type=float, nargs="*", help="only the grid / horizon / random-guess check at these F")
    ap.add_argument("--check-runs", nargs="*", default=["random", "dt5", "h4"], help="which checks: random, dt5, h4")
    ap.add_argument("--starts", nargs="*", default=["hover", "tilt", "yaw"], help="initial guesses (plus continuation in F)")
    ap.add_argument("--downward", action="store_true", help="also continue down in F")
    ap.add_argument("--fractions", type=float, nargs="*", default=FRACTIONS)
    ap.add_argument("--models", nargs="*", default=["box", "rotors", "lag"], help="solve these (results cached in /tmp)")
    ap.add_argument("--report", action="store_true", help="only merge the cached results: table and png")
    args = ap.parse_args()
    CACHE.mkdir(exist_ok=True)
    if args.check:
        for F in args.check:
            check(F, args.check_runs, print)
        return 0
    if not args.report:
        for kind in args.models:
            t0 = time.time()
            seeds = None
            if kind == "lag" and (CACHE / "rotors.pkl").exists():
                seeds = pickle.loads((CACHE / "rotors.pkl").read_bytes())
            path = CACHE / f"{kind}.pkl"
            # Results accumulate over runs: keep the best value found for each F.
            old = pickle.loads(path.read_bytes()) if path.exists() else {}
            best = solve_many(Model(kind), args.fractions, args.starts, seeds_from=seeds, downward=args.downward, prior=old)
            for F, r in best.items():
                r["elapsed"] = time.time() - t0
                if F not in old or r["sim_max"] < old[F]["sim_max"]:
                    old[F] = r
            path.write_bytes(pickle.dumps(old))
            print(f"{kind}: {time.time() - t0:.0f} s")
    report(args.fractions)
    return 0


def report(fr) -> None:
    d = {k: pickle.loads((CACHE / f"{k}.pkl").read_bytes()) if (CACHE / f"{k}.pkl").exists() else {} for k in ("rotors", "box", "lag")}
    rotors, box, lag = d["rotors"], d["box"], d["lag"]

    def cell(m, F):
        return f"{m[F]['sim_max']:.3f} m" if F in m else "-"

    rows = ["| F (x m g) | rotor limits | input box | rotor limits + 20 ms lag |", "|---|---|---|---|"]
    rows += [f"| {F:.1f} | {cell(rotors, F)} | {cell(box, F)} | {cell(lag, F)} |" for F in fr]
    detail = ["| model | F | max error (m) | at t (s) | max x (m) | min z (m) | max tilt (deg) | best start |", "|---|---|---|---|---|---|---|---|"]
    for name, m in (("rotors", rotors), ("box", box), ("lag", lag)):
        for F in fr:
            if F in m:
                r = m[F]
                detail.append(f"| {name} | {F:.1f} | {r['sim_max']:.3f} | {r['t_max']:.3f} | {r['x_max']:.3f} | {r['z_min']:.3f} | "
                              f"{r['tilt_max']:.1f} | {r['label']} |")
    text = "\n".join(rows) + "\n\n" + "\n".join(detail)
    print("\n" + text)
    (CACHE / "table.md").write_text(text + "\n")
    plot(rotors, box, lag, Path(__file__).with_suffix(".png"))


def plot(rotors, box, lag, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(12, 3.0), dpi=80)
    styles = {"rotors": "-", "box": ":", "lag": "--"}
    colors = {1.8: "tab:blue", 1.9: "tab:red"}
    for name, d in (("rotors", rotors), ("box", box), ("lag", lag)):
        for F in (1.8, 1.9):
            if F not in d:
                continue
            ts, xs = d[F]["ts"], d[F]["xs"]
            kw = {"ls": styles[name], "color": colors[F], "lw": 1.2, "label": f"{name} {F}"}
            axes[0].plot(ts, xs[:, 0], **kw)
            axes[1].plot(ts, xs[:, 2], **kw)
            axes[2].plot(ts, tilt_deg(xs), **kw)
            axes[3].plot(ts, np.linalg.norm(xs[:, :3], axis=1), **kw)
    axes[3].axhline(0.5, color="k", lw=0.8, ls="-.")
    for ax, title in zip(axes, ["x (m)", "z (m)", "tilt (deg)", "|r| (m), loss threshold 0.5"]):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.set_xlim(0, 2.5)
    axes[0].legend(fontsize=6)
    fig.suptitle("Best step-wind trajectories (wind F m g along +x from t = 0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    sys.exit(main())
