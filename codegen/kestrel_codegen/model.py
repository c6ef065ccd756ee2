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


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value and abs(value) != float("inf")


class Soft:
    """The price of violating a row: ``l1 s + ½ l2 s²`` for a violation ``s``.

    ``l1`` and ``l2`` apply to every side of the row that has a bound; the
    keyword arguments ``l1_lower``, ``l1_upper``, ``l2_lower``, ``l2_upper``
    set one side each and win over them. Penalties are not multiplied by
    the step (acados' convention for ``zl, zu, Zl, Zu``). All must be finite
    and ``>= 0``; the runtime can change them per stage.
    """

    def __init__(
        self,
        l1: float = 0.0,
        l2: float = 0.0,
        *,
        l1_lower: float | None = None,
        l1_upper: float | None = None,
        l2_lower: float | None = None,
        l2_upper: float | None = None,
    ):
        self.l1, self.l2 = l1, l2
        self.sides = {"l1_lower": l1_lower, "l1_upper": l1_upper, "l2_lower": l2_lower, "l2_upper": l2_upper}

    def resolve(self, row: str, lower: float | None, upper: float | None) -> dict:
        """The four penalties of row `row` with bounds `lower`, `upper`."""
        has = {"lower": lower is not None, "upper": upper is not None}
        out = {}
        for key, given in self.sides.items():
            kind, side = key.split("_")
            value = given if given is not None else (getattr(self, kind) if has[side] else 0.0)
            if not _finite(value) or value < 0:
                raise ValueError(f"row {row!r}: soft penalty {key} must be a finite number >= 0, got {value!r}")
            if value > 0 and not has[side]:
                raise ValueError(f"row {row!r}: soft penalty {key} = {value} on a side without a bound")
            out[key] = float(value)
        return out


def _check_bounds(row: str, lower: object, upper: object) -> tuple[float | None, float | None]:
    for side, value in (("lower", lower), ("upper", upper)):
        if value is not None and not _finite(value):
            raise ValueError(f"row {row!r}: {side} bound must be a finite number or None, got {value!r}")
    if lower is not None and upper is not None and lower > upper:
        raise ValueError(f"row {row!r}: lower bound {lower} > upper bound {upper}")
    return (None if lower is None else float(lower), None if upper is None else float(upper))


def _check_soft(row: str, soft: object, lower: float | None, upper: float | None) -> dict | None:
    if soft is None:
        return None
    if not isinstance(soft, Soft):
        raise ValueError(f"row {row!r}: soft must be a Soft(...) or None, got {soft!r}")
    return soft.resolve(row, lower, upper)


class Constraint:
    """One named row of the path constraints (see `Model.constraint`)."""

    def __init__(
        self,
        name: str,
        expr: ca.SX,
        lower: float | None,
        upper: float | None,
        terminal: bool,
        initial: bool,
        soft: dict | None,
    ):
        self.name = name
        self.expr = expr
        self.lower = lower
        self.upper = upper
        self.terminal = terminal
        self.initial = initial
        self.soft = soft


class Bound:
    """A bound on one state or input by name (see `Model.state_bound`, `Model.input_bound`)."""

    def __init__(self, name: str, index: int, lower: float | None, upper: float | None, soft: dict | None):
        self.name = name
        self.index = index
        self.lower = lower
        self.upper = upper
        self.soft = soft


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
        # Residual output names (least squares only).
        self.outputs: list[str] = []
        self.outputs_e: list[str] = []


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
        self.state_bounds: list[Bound] = []
        self.input_bounds: list[Bound] = []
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

    def constraint(
        self,
        name: str,
        *,
        lower: float | None = None,
        upper: float | None = None,
        terminal: bool = False,
        initial: bool | None = None,
        soft: Soft | None = None,
    ):
        """Decorator: one named path-constraint row ``lower <= h(x, u, p) <= upper``.

        The function returns one SX expression. ``None`` means no bound on
        that side; the bounds are defaults that the runtime can change per
        stage. Rows apply at the stages 1..N-1; ``initial`` adds stage 0
        (default: when ``h`` depends on u, since x0 is fixed and only u0 is
        free there), ``terminal=True`` adds x_N, which needs ``h`` to be
        independent of u. ``soft=Soft(...)`` lets the row be violated at a
        price instead of being hard.

        A row linear in ``(x, u)`` with a constant Jacobian (``h = C x + D u``,
        no parameter in ``C``, ``D``, zero at the origin) and not terminal is
        emitted as constant ``C``, ``D`` rows without a kernel.
        """
        self._check_row_name("constraints", name)
        lower, upper = _check_bounds(name, lower, upper)
        penalties = _check_soft(name, soft, lower, upper)

        def wrap(fn: Callable[[Symbols, Symbols, Symbols], object]):
            expr = ca.SX(fn(self.x, self.u, self.p))
            if expr.shape != (1, 1):
                raise ValueError(f"constraint {name!r}: h returns shape {expr.shape}, expected one row")
            in_u = ca.depends_on(expr, self.u.vec)
            if terminal and in_u:
                raise ValueError(f"constraint {name!r}: a terminal row cannot depend on the inputs")
            first = in_u if initial is None else bool(initial)
            self.constraints.append(Constraint(name, expr, lower, upper, bool(terminal), first, penalties))
            return fn

        return wrap

    def state_bound(self, name: str, *, lower: float | None = None, upper: float | None = None, soft: Soft | None = None):
        """A bound ``lower <= x[name] <= upper`` on the stages 1..N (x0 is fixed).

        One of the bounds may be None; ``soft=Soft(...)`` makes it soft. The
        row is called by the state's name at run time.
        """
        return self._bound("state", self.x, self.state_bounds, name, lower, upper, soft)

    def input_bound(self, name: str, *, lower: float | None = None, upper: float | None = None, soft: Soft | None = None):
        """A bound ``lower <= u[name] <= upper`` on the stages 0..N-1; as `state_bound`."""
        return self._bound("input", self.u, self.input_bounds, name, lower, upper, soft)

    def _bound(self, kind, symbols, into, name, lower, upper, soft) -> Bound:
        if name not in symbols.names:
            raise ValueError(f"{kind} bound: the model has no {kind} named {name!r}; have {symbols.names}")
        self._check_row_name(f"{kind} bounds", name)
        lower, upper = _check_bounds(name, lower, upper)
        if lower is None and upper is None:
            raise ValueError(f"{kind} bound {name!r}: give a lower or an upper bound")
        bound = Bound(name, symbols.names.index(name), lower, upper, _check_soft(name, soft, lower, upper))
        into.append(bound)
        return bound

    def _check_row_name(self, kind: str, name: str) -> None:
        """Rows of all kinds share one namespace: the runtime sets them by name."""
        taken = [*(c.name for c in self.constraints), *(b.name for b in self.state_bounds + self.input_bounds)]
        if name in taken:
            raise ValueError(f"{kind}: a row named {name!r} is already declared")
        _check_names(kind, [name])

    def least_squares(
        self,
        name: str,
        stage: Callable[[Symbols, Symbols, Symbols], object],
        terminal: Callable[[Symbols, Symbols], object] | None = None,
        *,
        names: Sequence[str] | None = None,
        terminal_names: Sequence[str] | None = None,
    ) -> Cost:
        """A least-squares cost ``sum_k h ½‖y(x_k, u_k, p_k) − yref_k‖²_W + ½‖y_e(x_N, p) − yref_e‖²_We``.

        `stage` returns the residual ``y`` (a list of SX or a column),
        `terminal` the terminal residual ``y_e`` of ``(x, p)`` or None for no
        terminal term. Weights and references are set at run time. A residual
        that is linear in ``(x, u)`` (constant Jacobian, zero at the origin)
        is emitted as the constant matrices ``Vx``, ``Vu`` (``Vx_e``) and
        needs no kernel; any other gets its residual, Jacobian and the
        Hessian of ``vᵀy`` for the exact Hessian.

        Each residual output has a name, by which the runtime sets its weight:
        `names` (`terminal_names`) if given, else the name of the state or
        input an output is, else ``y<i>`` (``y_e<i>``).
        """
        y = _column(stage(self.x, self.u, self.p))
        y_e = None if terminal is None else _column(terminal(self.x, self.p))
        for what, expr in (("stage", y), ("terminal", y_e)):
            if expr is not None and (expr.shape[1] != 1 or expr.shape[0] == 0):
                raise ValueError(f"cost {name!r}: the {what} residual has shape {expr.shape}, expected a column")
        cost = Cost(name, "least_squares", y, y_e)
        cost.outputs = self._output_names(name, "stage", y, names, "y")
        cost.outputs_e = [] if y_e is None else self._output_names(name, "terminal", y_e, terminal_names, "y_e")
        return self._add_cost(cost)

    def _output_names(self, cost: str, what: str, y: ca.SX, given: Sequence[str] | None, stem: str) -> list[str]:
        if given is None:
            symbols = [*zip(self.x.names, ca.vertsplit(self.x.vec)), *zip(self.u.names, ca.vertsplit(self.u.vec))]
            given = []
            for i in range(y.shape[0]):
                match = [n for n, s in symbols if ca.is_equal(y[i], s)]
                given.append(match[0] if match and match[0] not in given else f"{stem}{i}")
        given = list(given)
        if len(given) != y.shape[0]:
            raise ValueError(f"cost {cost!r}: {len(given)} {what} output names for {y.shape[0]} outputs")
        _check_names(f"cost {cost!r} {what} outputs", given)
        return given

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
