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

The constraints of data/benchmark/constrained.toml, with its numbers as
defaults: the four rotor rows 0 <= (M^-1 u)_i <= F_max (hard; linear in u,
so emitted as constant D rows), the tilt limit 1 - 2 (qx^2 + qy^2) >=
cos(tilt_max) (the world-z component of the body z axis; soft) and the floor
pz >= z_min (soft). The nominal OCP uses none of them.
"""

import math
import tomllib
from pathlib import Path

from kestrel_codegen import Model, Soft

SPEC = Path(__file__).resolve().parents[2] / "data" / "benchmark" / "quadrotor.toml"
CONSTRAINED = SPEC.with_name("constrained.toml")
SOURCES = [SPEC, CONSTRAINED]

_vehicle = tomllib.loads(SPEC.read_text())["vehicle"]
_constrained = tomllib.loads(CONSTRAINED.read_text())
_tilt, _floor = _constrained["tilt"], _constrained["floor"]
_tilt_max = math.radians(_tilt["tilt_max_deg"])

# The states and parameters, shared with quadrotor_lag.py.
STATES = ["px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"]
PARAMETERS = {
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
}

MODEL = Model(
    "quadrotor",
    states=STATES,
    inputs=["fz", "tx", "ty", "tz"],
    parameters=PARAMETERS,
    doc="Rigid-body quadrotor with quaternion attitude, thrust and body torques as inputs.",
)


def rigid_body(x, fz, tx, ty, tz, p):
    """The derivatives of the 13 states under collective thrust `fz` and
    body torques `tx, ty, tz` (shared with quadrotor_lag.py)."""
    qw, qx, qy, qz = x.qw, x.qx, x.qy, x.qz
    wx, wy, wz = x.wx, x.wy, x.wz
    # R(q) e3, the body z axis in the world frame (not assuming |q| = 1).
    thrust_dir = [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]
    acc = [
        thrust_dir[0] * fz / p.mass + p.fext_x / p.mass,
        thrust_dir[1] * fz / p.mass + p.fext_y / p.mass,
        thrust_dir[2] * fz / p.mass + p.fext_z / p.mass - p.gravity,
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
        (tx + p.tau_ext_x - (wy * p.izz * wz - wz * p.iyy * wy)) / p.ixx,
        (ty + p.tau_ext_y - (wz * p.ixx * wx - wx * p.izz * wz)) / p.iyy,
        (tz + p.tau_ext_z - (wx * p.iyy * wy - wy * p.ixx * wx)) / p.izz,
    ]
    return [x.vx, x.vy, x.vz, *acc, *qdot, *wdot]


@MODEL.dynamics
def _f(x, u, p):
    return rigid_body(x, u.fz, u.tx, u.ty, u.tz, p)


# The rotor thrusts F = M^-1 u of the toml's mixer, in the closed form (and
# the operation order) of src/spec.rs's inverse_mixer. The mixer is made of
# vehicle constants, not model parameters, so the rows are constant D rows
# (no kernel); F_max is a bound, a number the runtime can change.
_a = 1.0 / (2.0 * _vehicle["arm"])
_b = 1.0 / (4.0 * (_vehicle["km"] / _vehicle["kf"]))
F_MAX = _vehicle["thrust_to_weight"] * _vehicle["mass"] * _vehicle["gravity"] / 4.0
INVERSE_MIXER = [
    (0.25, 0.0, -_a, _b),
    (0.25, _a, 0.0, -_b),
    (0.25, 0.0, _a, _b),
    (0.25, -_a, 0.0, -_b),
]
for _i, _row in enumerate(INVERSE_MIXER):
    # Hard, on the stages 0..N-1 (the rows depend on u).
    MODEL.constraint(f"rotor{_i + 1}", lower=0.0, upper=F_MAX)(
        lambda x, u, p, row=_row: sum(c * u[n] for c, n in zip(row, u.names) if c != 0.0)
    )


@MODEL.constraint(
    "tilt",
    lower=math.cos(_tilt_max),
    terminal=True,
    soft=Soft(l1=_tilt["soft_l1"], l2=_tilt["soft_l2"]),
)
def _tilt_row(x, u, p):
    return 1 - 2 * (x.qx * x.qx + x.qy * x.qy)


MODEL.state_bound("pz", lower=_floor["z_min"], soft=Soft(l1=_floor["soft_l1"], l2=_floor["soft_l2"]))


# The benchmark's cost: y = [x; u] at every stage, y_e = [r; q] at the end
# (data/benchmark/quadrotor.toml). Linear, so it is emitted as Vx, Vu, Vx_e.
MODEL.least_squares(
    "tracking",
    stage=lambda x, u, p: [*(x[n] for n in x.names), *(u[n] for n in u.names)],
    terminal=lambda x, p: [x.px, x.py, x.pz, x.qw, x.qx, x.qy, x.qz],
)
