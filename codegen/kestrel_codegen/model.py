"""Model declaration: named symbols, continuous dynamics and path constraints."""

from __future__ import annotations

import keyword
import re
from typing import Callable, Iterable, Mapping, Sequence

import casadi as ca

_IDENT = re.compile(r"^[a-z][a-z0-9_]*$")


def _check_names(kind: str, names: Sequence[str]) -> None:
    if not names and kind != "parameters":
        raise ValueError(f"{kind}: a model needs at least one")
    seen = set()
    for name in names:
        if not isinstance(name, str) or not _IDENT.match(name) or keyword.iskeyword(name):
            raise ValueError(
                f"{kind}: {name!r} is not a lower-case identifier "
                "(it becomes a Rust constant and a C-safe name)"
            )
        if name in seen:
            raise ValueError(f"{kind}: {name!r} is declared twice")
        seen.add(name)


class Symbols:
    """A symbolic vector whose entries are also reachable by name.

    ``s.vec`` is the CasADi column; ``s.name`` or ``s["name"]`` one entry.
    """

    def __init__(self, prefix: str, names: Sequence[str]):
        self.names = list(names)
        self.vec = ca.SX.sym(prefix, len(self.names))
        self._index = {n: i for i, n in enumerate(self.names)}

    def __getattr__(self, name: str) -> ca.SX:
        index = self.__dict__.get("_index", {})
        if name in index:
            return self.vec[index[name]]
        raise AttributeError(f"no symbol named {name!r}; have {self.names}")

    def __getitem__(self, name: str) -> ca.SX:
        return getattr(self, name)

    def __len__(self) -> int:
        return len(self.names)


class Constraint:
    """One named row of the path constraints (see `Model.constraint`)."""

    def __init__(self, name: str, expr: ca.SX, lower: float | None, upper: float | None, terminal: bool):
        self.name = name
        self.expr = expr
        self.lower = lower
        self.upper = upper
        self.terminal = terminal


class Model:
    """A continuous-time model ``x' = f(x, u, p)``.

    Args:
        name: lower-case identifier; prefixes every C symbol and names the
            generated Rust module.
        states, inputs: entry names, in order.
        parameters: name -> default value, in order. Parameters are runtime
            inputs of every kernel, so one generated model serves any vehicle.
        doc: one line shown in the generated Rust docs.
    """

    def __init__(
        self,
        name: str,
        states: Sequence[str],
        inputs: Sequence[str],
        parameters: Mapping[str, float] | Iterable[tuple[str, float]] = (),
        doc: str = "",
    ):
        _check_names("model name", [name])
        params = list(parameters.items()) if isinstance(parameters, Mapping) else list(parameters)
        _check_names("states", states)
        _check_names("inputs", inputs)
        _check_names("parameters", [n for n, _ in params])
        for n, v in params:
            if not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
                raise ValueError(f"parameters: default of {n!r} must be a finite number, got {v!r}")
        self.name = name
        self.doc = doc
        self.x = Symbols("x", states)
        self.u = Symbols("u", inputs)
        self.p = Symbols("p", [n for n, _ in params])
        self.parameter_defaults = [float(v) for _, v in params]
        self._f: ca.SX | None = None
        self.constraints: list[Constraint] = []

    def dynamics(self, fn: Callable[[Symbols, Symbols, Symbols], object]):
        """Decorator: set ``f(x, u, p)``; it returns a list of SX or an SX column."""
        value = fn(self.x, self.u, self.p)
        expr = ca.vertcat(*value) if isinstance(value, (list, tuple)) else ca.SX(value)
        if expr.shape != (len(self.x), 1):
            raise ValueError(
                f"dynamics of {self.name!r}: f returns shape {expr.shape}, "
                f"expected ({len(self.x)}, 1)"
            )
        self._f = expr
        return fn

    def constraint(self, name: str, *, lower: float | None = None, upper: float | None = None, terminal: bool = False):
        """Decorator: one named path-constraint row ``lower <= h(x, u, p) <= upper``.

        The function returns one SX expression. ``None`` means no bound on
        that side; the bounds are defaults that the runtime can change per
        stage. Rows apply at the stages 1..N-1 by default (x0 is fixed);
        ``terminal=True`` also imposes the row on x_N, which needs ``h`` to be
        independent of u.
        """
        _check_names("constraints", [*(c.name for c in self.constraints), name])
        for side, value in (("lower", lower), ("upper", upper)):
            if value is not None and (not isinstance(value, (int, float)) or value != value or abs(value) == float("inf")):
                raise ValueError(f"constraint {name!r}: {side} bound must be a finite number or None, got {value!r}")
        if lower is not None and upper is not None and lower > upper:
            raise ValueError(f"constraint {name!r}: lower bound {lower} > upper bound {upper}")

        def wrap(fn: Callable[[Symbols, Symbols, Symbols], object]):
            expr = ca.SX(fn(self.x, self.u, self.p))
            if expr.shape != (1, 1):
                raise ValueError(f"constraint {name!r}: h returns shape {expr.shape}, expected one row")
            if terminal and ca.depends_on(expr, self.u.vec):
                raise ValueError(f"constraint {name!r}: a terminal row cannot depend on the inputs")
            self.constraints.append(
                Constraint(name, expr, None if lower is None else float(lower), None if upper is None else float(upper), terminal)
            )
            return fn

        return wrap

    @property
    def f(self) -> ca.SX:
        if self._f is None:
            raise ValueError(f"model {self.name!r} has no dynamics; decorate a function with @model.dynamics")
        return self._f
