"""Model declaration: named symbols, continuous dynamics, path constraints and costs."""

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


class Cost:
    """One named cost of a model (see `Model.least_squares` and `Model.general_cost`).

    ``kind`` is ``"least_squares"`` (residuals ``y(x, u, p)``, ``y_e(x, p)``,
    weighted at run time) or ``"general"`` (``l(x, u, p)``, ``l_e(x, p)``).
    ``terminal`` is None when the cost has no terminal term.
    """

    def __init__(self, name: str, kind: str, stage: ca.SX, terminal: ca.SX | None):
        self.name = name
        self.kind = kind
        self.stage = stage
        self.terminal = terminal


def _column(value: object) -> ca.SX:
    return ca.vertcat(*value) if isinstance(value, (list, tuple)) else ca.SX(value)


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
        self.costs: list[Cost] = []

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

    def least_squares(
        self,
        name: str,
        stage: Callable[[Symbols, Symbols, Symbols], object],
        terminal: Callable[[Symbols, Symbols], object] | None = None,
    ) -> Cost:
        """A least-squares cost ``sum_k h ½‖y(x_k, u_k, p_k) − yref_k‖²_W + ½‖y_e(x_N, p) − yref_e‖²_We``.

        `stage` returns the residual ``y`` (a list of SX or a column),
        `terminal` the terminal residual ``y_e`` of ``(x, p)`` or None for no
        terminal term. Weights and references are set at run time. A residual
        that is linear in ``(x, u)`` (constant Jacobian, zero at the origin)
        is emitted as the constant matrices ``Vx``, ``Vu`` (``Vx_e``) and
        needs no kernel; any other gets its residual, Jacobian and the
        Hessian of ``vᵀy`` for the exact Hessian.
        """
        y = _column(stage(self.x, self.u, self.p))
        y_e = None if terminal is None else _column(terminal(self.x, self.p))
        for what, expr in (("stage", y), ("terminal", y_e)):
            if expr is not None and (expr.shape[1] != 1 or expr.shape[0] == 0):
                raise ValueError(f"cost {name!r}: the {what} residual has shape {expr.shape}, expected a column")
        return self._add_cost(Cost(name, "least_squares", y, y_e))

    def general_cost(
        self,
        name: str,
        stage: Callable[[Symbols, Symbols, Symbols], object],
        terminal: Callable[[Symbols, Symbols], object] | None = None,
    ) -> Cost:
        """A general cost ``sum_k h l(x_k, u_k, p_k) + l_e(x_N, p)`` (acados' EXTERNAL).

        `stage` and `terminal` return one SX expression each; the terminal
        term may be None. Emitted with gradient and Hessian, so it is solved
        with the exact Hessian of the cost (and, if chosen at run time, of
        the whole Lagrangian).
        """
        l = ca.SX(stage(self.x, self.u, self.p))
        l_e = None if terminal is None else ca.SX(terminal(self.x, self.p))
        for what, expr in (("stage", l), ("terminal", l_e)):
            if expr is not None and expr.shape != (1, 1):
                raise ValueError(f"cost {name!r}: the {what} cost has shape {expr.shape}, expected a scalar")
        return self._add_cost(Cost(name, "general", l, l_e))

    def _add_cost(self, cost: Cost) -> Cost:
        _check_names("costs", [*(c.name for c in self.costs), cost.name])
        if cost.terminal is not None and ca.depends_on(cost.terminal, self.u.vec):
            raise ValueError(f"cost {cost.name!r}: the terminal term cannot depend on the inputs")
        self.costs.append(cost)
        return cost

    @property
    def f(self) -> ca.SX:
        if self._f is None:
            raise ValueError(f"model {self.name!r} has no dynamics; decorate a function with @model.dynamics")
        return self._f
