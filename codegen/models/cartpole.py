"""Cart-pole: a cart on a rail with a pendulum on a frictionless hinge.

theta = 0 is the pole hanging down; the input is the horizontal force on the
cart. The equations are the classic ones for a point mass at the pole's end
(e.g. Tedrake, Underactuated Robotics, ch. 3). This model exists to prove the
pipeline has nothing quadrotor-specific in it.
"""

import casadi as ca

from kestrel_codegen import Model

SOURCES = []

MODEL = Model(
    "cartpole",
    states=["pos", "theta", "vel", "omega"],
    inputs=["force"],
    parameters={"mass_cart": 1.0, "mass_pole": 0.1, "length": 0.5, "gravity": 9.81},
    doc="Cart-pole (pole angle 0 hanging down), force on the cart as input.",
)


@MODEL.dynamics
def _f(x, u, p):
    s, c = ca.sin(x.theta), ca.cos(x.theta)
    mc, mp, l, g = p.mass_cart, p.mass_pole, p.length, p.gravity
    denom = mc + mp * s * s
    acc = (u.force + mp * s * (l * x.omega * x.omega + g * c)) / denom
    alpha = (-u.force * c - mp * l * x.omega * x.omega * c * s - (mc + mp) * g * s) / (l * denom)
    return [x.vel, x.omega, acc, alpha]
