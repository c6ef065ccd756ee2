"""Quadrotor: 13 states (position, velocity, unit quaternion, body rates),
inputs collective thrust and three body torques.

Exactly the [model] of data/benchmark/quadrotor.toml, written for any q (the
OCP does not re-normalise q along the horizon, so the algebraic form matters):

    r' = v
    v' = -g e3 + R(q) [0, 0, fz] / m + f_ext / m
    q' = 0.5 Omega(w) q
    w' = I^-1 (tau + tau_ext - w x (I w))

Mass, principal inertia, gravity, a world-frame external force f_ext and a
body-frame external torque tau_ext are parameters; their defaults are the
toml's Crazyflie values (f_ext = tau_ext = 0). The disturbances come last,
so the indices of the vehicle parameters are those of the toml.

One path constraint, the tilt limit of data/benchmark/constrained.toml: the
world-z component of the body z axis, 1 - 2 (qx^2 + qy^2) >= cos(tilt_max).
The nominal OCP does not use it; the constrained one makes it soft.
"""

import math
import tomllib
from pathlib import Path

from kestrel_codegen import Model

SPEC = Path(__file__).resolve().parents[2] / "data" / "benchmark" / "quadrotor.toml"
CONSTRAINED = SPEC.with_name("constrained.toml")
SOURCES = [SPEC, CONSTRAINED]

_vehicle = tomllib.loads(SPEC.read_text())["vehicle"]
_tilt_max = math.radians(tomllib.loads(CONSTRAINED.read_text())["tilt"]["tilt_max_deg"])

MODEL = Model(
    "quadrotor",
    states=["px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"],
    inputs=["fz", "tx", "ty", "tz"],
    parameters={
        "mass": _vehicle["mass"],
        "ixx": _vehicle["inertia"][0],
        "iyy": _vehicle["inertia"][1],
        "izz": _vehicle["inertia"][2],
        "gravity": _vehicle["gravity"],
        "fext_x": 0.0,
        "fext_y": 0.0,
        "fext_z": 0.0,
        "tau_ext_x": 0.0,
        "tau_ext_y": 0.0,
        "tau_ext_z": 0.0,
    },
    doc="Rigid-body quadrotor with quaternion attitude, thrust and body torques as inputs.",
)


@MODEL.dynamics
def _f(x, u, p):
    qw, qx, qy, qz = x.qw, x.qx, x.qy, x.qz
    wx, wy, wz = x.wx, x.wy, x.wz
    # R(q) e3, the body z axis in the world frame (not assuming |q| = 1).
    thrust_dir = [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]
    acc = [
        thrust_dir[0] * u.fz / p.mass + p.fext_x / p.mass,
        thrust_dir[1] * u.fz / p.mass + p.fext_y / p.mass,
        thrust_dir[2] * u.fz / p.mass + p.fext_z / p.mass - p.gravity,
    ]
    # 0.5 Omega(w) q
    qdot = [
        0.5 * (-wx * qx - wy * qy - wz * qz),
        0.5 * (wx * qw + wz * qy - wy * qz),
        0.5 * (wy * qw - wz * qx + wx * qz),
        0.5 * (wz * qw + wy * qx - wx * qy),
    ]
    # Euler's equations for principal axes: I w' = tau + tau_ext - w x (I w)
    wdot = [
        (u.tx + p.tau_ext_x - (wy * p.izz * wz - wz * p.iyy * wy)) / p.ixx,
        (u.ty + p.tau_ext_y - (wz * p.ixx * wx - wx * p.izz * wz)) / p.iyy,
        (u.tz + p.tau_ext_z - (wx * p.iyy * wy - wy * p.ixx * wx)) / p.izz,
    ]
    return [x.vx, x.vy, x.vz, *acc, *qdot, *wdot]


@MODEL.constraint("tilt", lower=math.cos(_tilt_max), terminal=True)
def _tilt(x, u, p):
    return 1 - 2 * (x.qx * x.qx + x.qy * x.qy)


# The benchmark's cost: y = [x; u] at every stage, y_e = [r; q] at the end
# (data/benchmark/quadrotor.toml). Linear, so it is emitted as Vx, Vu, Vx_e.
MODEL.least_squares(
    "tracking",
    stage=lambda x, u, p: [*(x[n] for n in x.names), *(u[n] for n in u.names)],
    terminal=lambda x, p: [x.px, x.py, x.pz, x.qw, x.qx, x.qy, x.qz],
)
