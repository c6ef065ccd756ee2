"""Kinematic bicycle: a car that rolls without slip, steered at the front.

    x' = v cos(heading)        y' = v sin(heading)
    heading' = v tan(steer) / wheelbase
    v' = accel

A model kestrel itself does not ship: this template shows the path for your own.
"""

import casadi as ca

from kestrel_codegen import Model

MODEL = Model(
    "car",
    states=["px", "py", "heading", "speed"],
    inputs=["accel", "steer"],
    parameters={"wheelbase": 2.5},
    doc="Kinematic bicycle (position, heading, speed), acceleration and front steering angle as inputs.",
)


@MODEL.dynamics
def _f(x, u, p):
    return [
        x.speed * ca.cos(x.heading),
        x.speed * ca.sin(x.heading),
        x.speed * ca.tan(u.steer) / p.wheelbase,
        u.accel,
    ]
