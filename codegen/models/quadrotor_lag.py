"""Quadrotor with first-order motor lag: the 13 states of `quadrotor.py`
plus the wrench the rotors give (collective thrust and three body torques,
`fz_a, tx_a, ty_a, tz_a`), which follows the commanded one (the inputs)
through a first-order lag with time constant `motor_tau`:

    a' = (u - a) / motor_tau

and drives the rigid body in place of `u`. With equal rotors and a linear
mixer, a lag on every rotor thrust is the same lag on the wrench, so the
plan knows that thrust does not follow the command at once. The rotor rows
of the constrained variant apply to the command (what the plant clips).
The cost penalises the acting wrench as the benchmark penalises its input,
and the command lightly.
"""

import tomllib
from pathlib import Path

from kestrel_codegen import Model

SPEC = Path(__file__).resolve().parents[2] / "data" / "benchmark" / "quadrotor.toml"
SOURCES = [SPEC]

_vehicle = tomllib.loads(SPEC.read_text())["vehicle"]

MODEL = Model(
    "quadrotor_lag",
    states=[
        "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
        "fz_a", "tx_a", "ty_a", "tz_a",
    ],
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
        "motor_tau": 0.02,
    },
    doc="Rigid-body quadrotor whose thrust and torques follow the commanded ones through a first-order motor lag.",
)


@MODEL.dynamics
def _f(x, u, p):
    qw, qx, qy, qz = x.qw, x.qx, x.qy, x.qz
    wx, wy, wz = x.wx, x.wy, x.wz
    fz, tx, ty, tz = x.fz_a, x.tx_a, x.ty_a, x.tz_a
    thrust_dir = [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]
    acc = [
        thrust_dir[0] * fz / p.mass + p.fext_x / p.mass,
        thrust_dir[1] * fz / p.mass + p.fext_y / p.mass,
        thrust_dir[2] * fz / p.mass + p.fext_z / p.mass - p.gravity,
    ]
    qdot = [
        0.5 * (-wx * qx - wy * qy - wz * qz),
        0.5 * (wx * qw + wz * qy - wy * qz),
        0.5 * (wy * qw - wz * qx + wx * qz),
        0.5 * (wz * qw + wy * qx - wx * qy),
    ]
    wdot = [
        (tx + p.tau_ext_x - (wy * p.izz * wz - wz * p.iyy * wy)) / p.ixx,
        (ty + p.tau_ext_y - (wz * p.ixx * wx - wx * p.izz * wz)) / p.iyy,
        (tz + p.tau_ext_z - (wx * p.iyy * wy - wy * p.ixx * wx)) / p.izz,
    ]
    lag = [(u.fz - fz) / p.motor_tau, (u.tx - tx) / p.motor_tau, (u.ty - ty) / p.motor_tau, (u.tz - tz) / p.motor_tau]
    return [x.vx, x.vy, x.vz, *acc, *qdot, *wdot, *lag]


_a = 1.0 / (2.0 * _vehicle["arm"])
_b = 1.0 / (4.0 * (_vehicle["km"] / _vehicle["kf"]))
_f_max = _vehicle["thrust_to_weight"] * _vehicle["mass"] * _vehicle["gravity"] / 4.0
_inverse_mixer = [
    (0.25, 0.0, -_a, _b),
    (0.25, _a, 0.0, -_b),
    (0.25, 0.0, _a, _b),
    (0.25, -_a, 0.0, -_b),
]
for _i, _row in enumerate(_inverse_mixer):
    MODEL.constraint(f"rotor{_i + 1}", lower=0.0, upper=_f_max)(
        lambda x, u, p, row=_row: sum(c * u[n] for c, n in zip(row, u.names) if c != 0.0)
    )

# y = [x; u] at every stage (21), y_e = [r; q] at the end.
MODEL.least_squares(
    "tracking",
    stage=lambda x, u, p: [*(x[n] for n in x.names), *(u[n] for n in u.names)],
    terminal=lambda x, p: [x.px, x.py, x.pz, x.qw, x.qx, x.qy, x.qz],
)
