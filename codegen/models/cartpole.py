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


# Two costs, so that both nonlinear kinds have an in-tree model.
# A nonlinear least-squares residual: the pole's direction as (sin, cos),
# with reference (0, -1) for upright.
MODEL.least_squares(
    "upright",
    stage=lambda x, u, p: [x.pos, ca.sin(x.theta), ca.cos(x.theta), x.vel, x.omega, u.force],
    terminal=lambda x, p: [x.pos, ca.sin(x.theta), ca.cos(x.theta), x.vel, x.omega],
)


def _pole_energy(x, p):
    """Kinetic and potential energy of the pole's end per unit mass, 0 hanging at rest."""
    return 0.5 * (p.length * x.omega) ** 2 + p.gravity * p.length * (1 - ca.cos(x.theta))


# A general cost (not a sum of squares of residuals): bring the cart to the
# origin and take the pole's energy out, which is quartic in the rate.
MODEL.general_cost(
    "calm",
    stage=lambda x, u, p: x.pos**2 + 0.1 * x.vel**2 + _pole_energy(x, p) ** 2 + 0.01 * u.force**2,
    terminal=lambda x, p: 10 * (x.pos**2 + x.vel**2) + 10 * _pole_energy(x, p) ** 2,
)
