"""kestrel-codegen: declare a model once, emit C kernels and a manifest.

The ``kestrel-codegen`` package is installed with
``pip install path/to/kestrel/codegen``; its command writes
``<out>/<name>/{<name>.c, <name>.h, manifest.json}`` per model file::

    kestrel-codegen generate PATH [PATH ...] --out DIR [--model NAME ...]

Each PATH is a model file or a folder of them (``python -m kestrel_codegen``
is the same command). A model file defines ``MODEL`` and, optionally,
``SOURCES``: the extra files it reads, hashed into the manifest. ``MODEL`` is
a name, named states, inputs and parameters (with defaults) and the
continuous dynamics ``f(x, u, p)`` written with CasADi SX expressions::

    from kestrel_codegen import Model

    MODEL = Model(
        "cartpole",
        states=["pos", "theta", "vel", "omega"],
        inputs=["force"],
        parameters={"mass_cart": 1.0, "mass_pole": 0.1},
    )

    @MODEL.dynamics
    def f(x, u, p):
        ...  # x.pos, u.force, p.mass_cart are SX scalars; return a list or SX

From Python, ``emit(MODEL, out_dir, SOURCES, model_file=path)`` does the same
for one model. The build script of the Rust crate reads only the manifest; it
never parses C. Generated code is reproducible only with the pinned CasADi,
`CASADI_VERSION`, which the command checks.
"""

__version__ = "0.1.0"
# Also pinned in pyproject.toml (a test checks that the two agree).
CASADI_VERSION = "3.8.2"

__all__ = ["CASADI_VERSION", "Model", "Soft", "Symbols", "__version__", "emit"]

try:
    from .emit import emit
    from .model import Model, Soft, Symbols
except ModuleNotFoundError as _missing:
    if _missing.name != "casadi":
        raise

    # Without CasADi, `kestrel-codegen` still runs to say how to install it.
    def __getattr__(name: str) -> object:
        if name in __all__:
            raise ModuleNotFoundError(
                f"kestrel_codegen.{name} needs CasADi: python -m pip install casadi=={CASADI_VERSION}",
                name="casadi",
            )
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
