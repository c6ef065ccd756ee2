"""The benchmark spec (data/benchmark/quadrotor.toml) as the acados side needs it.

Only this module reads the toml. Everything numeric (vehicle, horizon, step,
weights, bounds, closed-loop timing, trajectories) comes from it; the
formulas are the ones written in the toml's comments.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

NX, NU = 13, 4
NY, NY_E = NX + NU, 7
# terminal output ye = [r; q] = x[0:3] and x[6:10]
TERMINAL_ROWS = (0, 1, 2, 6, 7, 8, 9)
NOMINAL_SCENARIOS = ("line", "circle", "lemniscate")


@dataclass(frozen=True)
class Spec:
    path: Path
    sha256: str
    raw: dict
    mass: float
    gravity: float
    inertia: tuple
    lbu: np.ndarray
    ubu: np.ndarray
    u_hover: np.ndarray
    horizon: int
    step: float
    w_stage: np.ndarray       # diagonal of W (17)
    w_terminal: np.ndarray    # diagonal of W_e (7)
    control_period: float
    plant_step: float
    sqp_tol: float
    sqp_max_iter: int

    @property
    def substeps(self) -> int:
        """Plant steps per control period."""
        n = round(self.control_period / self.plant_step)
        if n < 1 or abs(n * self.plant_step - self.control_period) > 1e-9 * self.control_period:
            raise ValueError("control_period is not a whole multiple of plant_step")
        return n

    @property
    def stride(self) -> int:
        """OCP step in control periods (the reference is sampled on the control grid)."""
        n = round(self.step / self.control_period)
        if n < 1 or abs(n * self.control_period - self.step) > 1e-12:
            raise ValueError("ocp step is not a whole multiple of control_period")
        return n


def load(path: Path) -> Spec:
    data = Path(path).read_bytes()
    raw = tomllib.loads(data.decode())
    veh, ocp, cl, sv = raw["vehicle"], raw["ocp"], raw["closed_loop"], raw.get("solver", {})
    if ocp.get("integrator", "rk4") != "rk4":
        raise ValueError("the harness implements integrator = 'rk4' only")
    if ocp.get("input_bounds", "rotor-box") != "rotor-box":
        raise ValueError("the harness implements input_bounds = 'rotor-box' only")
    m, g = float(veh["mass"]), float(veh["gravity"])
    f_max = float(veh["thrust_to_weight"]) * m * g / 4.0       # one rotor
    arm, drag = float(veh["arm"]), float(veh["km"]) / float(veh["kf"])
    # rotor box: fz in [0, 4 F], tx, ty in +-arm F, tz in +-2 (km/kf) F
    ubu = np.array([4.0 * f_max, arm * f_max, arm * f_max, 2.0 * drag * f_max])
    lbu = np.array([0.0, -ubu[1], -ubu[2], -ubu[3]])

    def vec(key, n):
        v = np.asarray(ocp[key], dtype=float)
        if v.shape != (n,):
            raise ValueError(f"[ocp] {key}: expected {n} entries")
        return v

    w_stage = np.concatenate([vec("w_position", 3), vec("w_velocity", 3), vec("w_quaternion", 4),
                              vec("w_rate", 3), vec("w_input", 4)])
    w_terminal = np.concatenate([vec("w_terminal_position", 3), vec("w_terminal_quaternion", 4)])
    return Spec(path=Path(path).resolve(), sha256=hashlib.sha256(data).hexdigest(), raw=raw,
                mass=m, gravity=g, inertia=tuple(float(x) for x in veh["inertia"]),
                lbu=lbu, ubu=ubu, u_hover=np.array([m * g, 0.0, 0.0, 0.0]),
                horizon=int(ocp["horizon_steps"]), step=float(ocp["step"]),
                w_stage=w_stage, w_terminal=w_terminal,
                control_period=float(cl["control_period"]), plant_step=float(cl["plant_step"]),
                sqp_tol=float(sv.get("sqp_tol", 1e-6)), sqp_max_iter=int(sv.get("sqp_max_iter", 50)))


# ---------------------------------------------------------------------------
# dynamics, written once for casadi symbols and for floats
# ---------------------------------------------------------------------------
def xdot(x, u, spec: Spec, vertcat):
    """[model] of the toml: r' = v, v' = -g e3 + R(q) e3 fz / m,
    q' = Omega(w) q / 2, w' = I^-1 (tau - w x I w), I diagonal."""
    m, g = spec.mass, spec.gravity
    jx, jy, jz = spec.inertia
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    fz, tx, ty, tz = u[0], u[1], u[2], u[3]
    acc = fz / m
    return vertcat(
        x[3], x[4], x[5],
        2.0 * (qx * qz + qw * qy) * acc,
        2.0 * (qy * qz - qw * qx) * acc,
        (1.0 - 2.0 * (qx * qx + qy * qy)) * acc - g,
        0.5 * (-wx * qx - wy * qy - wz * qz),
        0.5 * (wx * qw + wz * qy - wy * qz),
        0.5 * (wy * qw - wz * qx + wx * qz),
        0.5 * (wz * qw + wy * qx - wx * qy),
        (tx - (jz - jy) * wy * wz) / jx,
        (ty - (jx - jz) * wz * wx) / jy,
        (tz - (jy - jx) * wx * wy) / jz,
    )


# ---------------------------------------------------------------------------
# reference trajectories ([trajectory.*])
# ---------------------------------------------------------------------------
def _s(t):      # quintic smoothstep
    return t ** 3 * (10.0 + t * (-15.0 + 6.0 * t))


def _ds(t):
    return 30.0 * t ** 2 * (1.0 - t) ** 2


def _S(t):      # integral of the smoothstep
    return t ** 4 * (2.5 + t * (-3.0 + t))


class Trajectory:
    """r(t), v(t) of one [trajectory.NAME]; held at the end value outside [0, duration]."""

    def __init__(self, name: str, spec: Spec):
        p = spec.raw["trajectory"][name]
        self.name, self.kind = name, p["kind"]
        self.duration = float(p["duration"])
        self.yaw = float(p.get("yaw", 0.0))
        if self.kind == "quintic_line":
            a, b, T = np.asarray(p["start"], float), np.asarray(p["end"], float), float(p["move_duration"])
            self.start = a
            self._f = lambda t: self._segment(a, b, T, t)
        elif self.kind == "ascend_circle":
            self._circle(p)
        elif self.kind == "lemniscate3d":
            self._lemniscate(p)
        else:
            raise ValueError(f"trajectory {name}: kind {self.kind!r} is not a nominal trajectory")

    @staticmethod
    def _segment(a, b, T, t):
        tau = min(max(t / T, 0.0), 1.0)
        return a + (b - a) * _s(tau), (b - a) * _ds(tau) / T

    def _circle(self, p):
        c, R = np.asarray(p["center"], float), float(p["radius"])
        Ta = float(p["ascent_duration"])
        laps = int(p["laps"])
        Tc = float(p["lap_duration"]) * laps
        total = 2.0 * math.pi * laps
        self.start = np.asarray(p["start"], float)
        top = c + np.array([R, 0.0, 0.0])

        def f(t):
            if t < Ta:
                return self._segment(self.start, top, Ta, t)
            tau = min((t - Ta) / Tc, 1.0)
            beta, dbeta = total * _s(tau), total * _ds(tau) / Tc
            cb, sb = math.cos(beta), math.sin(beta)
            return c + R * np.array([cb, sb, 0.0]), R * dbeta * np.array([-sb, cb, 0.0])
        self._f = f

    def _lemniscate(self, p):
        c = np.asarray(p["center"], float)
        ax, ay, az = (float(v) for v in p["amplitude"])
        w = 2.0 * math.pi / float(p["lap_period"])
        laps = int(p["laps"])
        Tr = float(p["ramp_duration"])
        Tc = laps * float(p["lap_period"]) - Tr
        end_phase = 2.0 * math.pi * laps
        self.start = c + np.array([0.0, 0.0, az])

        def phase(t):
            if t < Tr:
                return w * Tr * _S(t / Tr), w * _s(t / Tr)
            if t < Tr + Tc:
                return w * Tr / 2.0 + w * (t - Tr), w
            if t < 2.0 * Tr + Tc:
                tau = (2.0 * Tr + Tc - t) / Tr
                return end_phase - w * Tr * _S(tau), w * _s(tau)
            return end_phase, 0.0

        def f(t):
            th, dth = phase(t)
            r = c + np.array([ax * math.sin(th), ay * math.sin(2.0 * th), az * math.cos(th)])
            v = np.array([ax * math.cos(th), 2.0 * ay * math.cos(2.0 * th), -az * math.sin(th)]) * dth
            return r, v
        self._f = f

    def __call__(self, t: float):
        """(r, v) at time t."""
        if t >= self.duration:
            r, _ = self._f(self.duration)
            return r, np.zeros(3)
        return self._f(max(t, 0.0))

    @property
    def q_ref(self) -> np.ndarray:
        return np.array([math.cos(0.5 * self.yaw), 0.0, 0.0, math.sin(0.5 * self.yaw)])


# ---------------------------------------------------------------------------
# the constrained variant (data/benchmark/constrained.toml)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Constrained:
    """The numbers of constrained.toml on top of a Spec: the four hard rotor
    rows 0 <= M^-1 u <= F_max, the soft tilt row 1 - 2 (qx^2 + qy^2) >=
    cos(tilt_max) and the soft floor z >= z_min (both on stages 1..N, lower
    side only, penalties z s + 0.5 Z s^2 per stage NOT scaled by the step)."""
    path: Path
    sha256: str
    f_max: float
    mixer: np.ndarray          # u = M F
    inverse_mixer: np.ndarray  # F = M^-1 u, the D of the rotor rows
    tilt_cos: float
    tilt_l1: float
    tilt_l2: float
    z_min: float
    floor_l1: float
    floor_l2: float


def mixer(spec: Spec) -> np.ndarray:
    """M of quadrotor.toml's [vehicle] comment: [fz, tx, ty, tz] = M [F1..F4]."""
    v = spec.raw["vehicle"]
    arm, k = float(v["arm"]), float(v["km"]) / float(v["kf"])
    return np.array([[1.0, 1.0, 1.0, 1.0], [0.0, arm, 0.0, -arm], [-arm, 0.0, arm, 0.0], [k, -k, k, -k]])


def load_constrained(path: Path, spec: Spec) -> Constrained:
    data = Path(path).read_bytes()
    raw = tomllib.loads(data.decode())
    if raw["inputs"]["per_rotor_thrust"] != "hard":
        raise ValueError("the harness implements per_rotor_thrust = 'hard' only")
    v = spec.raw["vehicle"]
    M = mixer(spec)
    tilt, floor = raw["tilt"], raw["floor"]
    return Constrained(path=Path(path).resolve(), sha256=hashlib.sha256(data).hexdigest(),
                       f_max=float(v["thrust_to_weight"]) * spec.mass * spec.gravity / 4.0,
                       mixer=M, inverse_mixer=np.linalg.inv(M),
                       tilt_cos=math.cos(math.radians(float(tilt["tilt_max_deg"]))),
                       tilt_l1=float(tilt["soft_l1"]), tilt_l2=float(tilt["soft_l2"]),
                       z_min=float(floor["z_min"]),
                       floor_l1=float(floor["soft_l1"]), floor_l2=float(floor["soft_l2"]))


def tilt(x) -> float:
    """World-z component of the body z axis, 1 - 2 (qx^2 + qy^2) (the tilt row)."""
    return 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
