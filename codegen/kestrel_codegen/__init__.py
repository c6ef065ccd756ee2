"""kestrel code generation: declare a model once, emit C kernels and a manifest.

A model is a name, named states, inputs and parameters (with defaults) and the
continuous dynamics ``f(x, u, p)`` written with CasADi SX expressions::

    from kestrel_codegen import Model

    model = Model(
        "cartpole",
        states=["pos", "theta", "vel", "omega"],
        inputs=["force"],
        parameters={"mass_cart": 1.0, "mass_pole": 0.1},
    )

    @model.dynamics
    def f(x, u, p):
        ...  # x.pos, u.force, p.mass_cart are SX scalars; return a list or SX

    emit(model, out_dir)

`emit` writes ``<out_dir>/<name>/{<name>.c, <name>.h, manifest.json}``. The
build script of the crate reads only the manifest; it never parses C.
"""

from .model import Model, Symbols
from .emit import emit

__all__ = ["Model", "Symbols", "emit"]
