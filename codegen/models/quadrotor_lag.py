"""Quadrotor with first-order motor lag: the 13 states of `quadrotor.py`
plus the wrench the rotors give (collective thrust and three body torques,
`fz_a, tx_a, ty_a, tz_a`), which follows the commanded one (the inputs)
through a first-order lag with time constant `motor_tau`:

    a' = (u - a) / motor_tau

and drives the rigid body of `quadrotor.py` in place of `u`. With equal
rotors and a linear mixer, a lag on every rotor thrust is the same lag on
the wrench, so the plan knows that thrust does not follow the command at
once. The rotor rows apply to the command (what the plant clips). The
stage cost's output is [x; u], as the quadrotor's.
"""

import importlib.util
from pathlib import Path

from kestrel_codegen import Model

# The rigid body, parameters and mixer are the quadrotor model's own.
_QUADROTOR = Path(__file__).with_name("quadrotor.py")
_spec = importlib.util.spec_from_file_location("kestrel_models.quadrotor_for_lag", _QUADROTOR)
_quadrotor = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_quadrotor)
SOURCES = [*_quadrotor.SOURCES, _QUADROTOR]

MODEL = Model(
    "quadrotor_lag",
    states=[*_quadrotor.STATES, "fz_a", "tx_a", "ty_a", "tz_a"],
    inputs=["fz", "tx", "ty", "tz"],
    parameters={**_quadrotor.PARAMETERS, "motor_tau": 0.02},
    doc="Rigid-body quadrotor whose thrust and torques follow the commanded ones through a first-order motor lag.",
)


@MODEL.dynamics
def _f(x, u, p):
    acting = [x.fz_a, x.tx_a, x.ty_a, x.tz_a]
    lag = [(c - a) / p.motor_tau for c, a in zip([u.fz, u.tx, u.ty, u.tz], acting)]
    return [*_quadrotor.rigid_body(x, *acting, p), *lag]


for _i, _row in enumerate(_quadrotor.INVERSE_MIXER):
    MODEL.constraint(f"rotor{_i + 1}", lower=0.0, upper=_quadrotor.F_MAX)(
        lambda x, u, p, row=_row: sum(c * u[n] for c, n in zip(row, u.names) if c != 0.0)
    )

# y = [x; u] at every stage (21), y_e = [r; q] at the end.
MODEL.least_squares(
    "tracking",
    stage=lambda x, u, p: [*(x[n] for n in x.names), *(u[n] for n in u.names)],
    terminal=lambda x, p: [x.px, x.py, x.pz, x.qw, x.qx, x.qy, x.qz],
)
