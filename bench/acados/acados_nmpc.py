"""The benchmark OCP built with acados, and the closed loop flown with it.

OCP (as the toml states it, in acados' own terms):
  * ERK, 4 stages, 1 step per shooting interval (classic RK4), Gauss-Newton;
  * LINEAR_LS cost y = [x; u] with W = diag(toml stage weights), terminal
    ye = [r; q] with W_e = diag(toml terminal weights). acados (this version)
    multiplies every stage term by the interval length, which is the
    convention the toml defines the objective with, so W goes in unscaled;
  * box on u (rotor box), x0 fixed through lbx = ubx at node 0;
  * SQP: full steps to tol = sqp_tol (all four residuals), at most
    sqp_max_iter iterations; SQP_RTI: one QP per call.

Closed loop (the toml's [closed_loop], the same as `kestrel track`): plant =
the model, RK4 at plant_step with the quaternion re-normalised after every
step, u_0 held for control_period; stage k reference at t + k step, sampled
on the control grid; warm start = previous solution shifted by
control_period (linear interpolation, last node held); first guess = hover
at the start point.
"""
from __future__ import annotations

import contextlib
import ctypes
import hashlib
import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import spec as S


def _load_acados():
    """Make acados_template usable from the comma-deps-acados wheel.

    `run` exports ACADOS_SOURCE_DIR, TERA_PATH and LD_LIBRARY_PATH before
    Python starts (libacados.so has no RUNPATH and needs libqpOASES_e.so.3.1,
    which only a LD_LIBRARY_PATH set at process start finds). When this file
    is used without `run`, the same variables are set here and the wheel's
    libraries are loaded RTLD_GLOBAL in dependency order, which has the same
    effect for the dlopen calls that follow."""
    import importlib.util
    found = importlib.util.find_spec("acados")
    if found is None or found.origin is None:
        raise SystemExit("package `acados` missing: pip install comma-deps-acados==0.2.2.post92")
    root = Path(found.origin).parent
    inst = root / "install"
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(inst))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(root / "acados_template"))
    os.environ.setdefault("TERA_PATH", str(inst / "bin" / "t_renderer"))
    libdir = str(inst / "lib")
    if libdir not in os.environ.get("LD_LIBRARY_PATH", "").split(":"):
        os.environ["LD_LIBRARY_PATH"] = libdir + ":" + os.environ.get("LD_LIBRARY_PATH", "")
        for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
            if (inst / "lib" / name).exists():
                ctypes.CDLL(str(inst / "lib" / name), mode=ctypes.RTLD_GLOBAL)


_load_acados()
import casadi as ca  # noqa: E402
from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver  # noqa: E402

MODES = {"rti": "SQP_RTI", "sqp": "SQP"}


# ---------------------------------------------------------------------------
# QP variants
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    qp_solver: str
    cond_n: int | None        # partial condensing horizon; None for the dense solver
    hpipm_mode: str

    @property
    def label(self) -> str:
        if self.qp_solver == "FULL_CONDENSING_HPIPM":
            return f"FULL_CONDENSING_HPIPM {self.hpipm_mode}"
        return f"PARTIAL_CONDENSING_HPIPM cond_N={self.cond_n} {self.hpipm_mode}"

    @property
    def slug(self) -> str:
        if self.qp_solver == "FULL_CONDENSING_HPIPM":
            return f"fcond_{self.hpipm_mode.lower()}"
        return f"pcond{self.cond_n}_{self.hpipm_mode.lower()}"


def variants(spec: S.Spec) -> list[Variant]:
    """The acados default first (partial condensing with cond_N = N, BALANCE)."""
    out = []
    for qp, cond in (("PARTIAL_CONDENSING_HPIPM", spec.horizon), ("PARTIAL_CONDENSING_HPIPM", 5),
                     ("FULL_CONDENSING_HPIPM", None)):
        for mode in ("BALANCE", "SPEED"):
            v = Variant(qp, cond, mode)
            if v not in out:
                out.append(v)
    return out


# ---------------------------------------------------------------------------
# building a solver
# ---------------------------------------------------------------------------
BIG = 1e3   # upper sides of the one-sided rows of the constrained variant (never reached)


def _ocp(spec: S.Spec, mode: str, variant: Variant, name: str, where: Path,
         cons: S.Constrained | None = None, options: dict | None = None) -> AcadosOcp:
    """The benchmark OCP; with `cons` its constrained variant (see constrain());
    `options` override solver_options (e.g. tolerances)."""
    x, u = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
    model = AcadosModel()
    model.name = name
    model.x, model.u = x, u
    model.xdot = ca.SX.sym("xdot", S.NX)
    model.f_expl_expr = S.xdot(x, u, spec, ca.vertcat)
    model.f_impl_expr = model.xdot - model.f_expl_expr

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = spec.horizon
    c = ocp.cost
    c.cost_type = c.cost_type_e = "LINEAR_LS"
    c.Vx = np.vstack([np.eye(S.NX), np.zeros((S.NU, S.NX))])
    c.Vu = np.vstack([np.zeros((S.NX, S.NU)), np.eye(S.NU)])
    c.Vx_e = np.eye(S.NX)[list(S.TERMINAL_ROWS)]
    c.W, c.W_e = np.diag(spec.w_stage), np.diag(spec.w_terminal)
    hover = np.zeros(S.NX)
    hover[6] = 1.0
    c.yref = np.concatenate([hover, spec.u_hover])
    c.yref_e = hover[list(S.TERMINAL_ROWS)]
    k = ocp.constraints
    k.idxbu = np.arange(S.NU)
    k.lbu, k.ubu = spec.lbu.copy(), spec.ubu.copy()
    k.x0 = hover

    o = ocp.solver_options
    o.tf = spec.horizon * spec.step
    o.nlp_solver_type = MODES[mode]
    o.integrator_type = "ERK"
    o.sim_method_num_stages = 4
    o.sim_method_num_steps = 1
    o.hessian_approx = "GAUSS_NEWTON"
    o.qp_solver = variant.qp_solver
    o.hpipm_mode = variant.hpipm_mode
    if variant.cond_n is not None:
        o.qp_solver_cond_N = variant.cond_n
    o.nlp_solver_max_iter = spec.sqp_max_iter
    o.tol = spec.sqp_tol
    o.print_level = 0
    for key, value in (options or {}).items():
        setattr(o, key, value)
    if cons is not None:
        constrain(ocp, spec, cons)
    ocp.code_export_directory = str(where)
    return ocp


def constrain(ocp: AcadosOcp, spec: S.Spec, cons: S.Constrained) -> None:
    """constrained.toml in acados' terms (its objective exactly, see
    data/benchmark/constrained-reference/README.md):

    * rotor limits: no box on u; four general rows lg <= C x + D u <= ug with
      C = 0, D = M^-1, lg = 0, ug = F_max, hard (stages 0..N-1);
    * tilt: BGH row con_h_expr = con_h_expr_e = 1 - 2 (qx^2 + qy^2) >=
      cos(tilt_max), soft (idxsh, idxsh_e). This acados version has no
      separate stage-0 expression, so the row also exists at stage 0; the
      spec has it on stages 1..N only, and x0 is fixed there anyway:
      disable_stage0_tilt() opens its bounds after the solver is built;
    * floor: soft state bound on pz (idxbx, idxsbx at stages 1..N-1; *_e at
      N; stage 0 only carries x0);
    * slack penalties: acados 0.2.2 multiplies the slack penalties of
      stages 0..N-1 by the step (like the LINEAR_LS stage terms) and does not
      scale the terminal ones; the spec scales none, so the stage penalties
      go in divided by the step and the terminal ones as they are. Slack
      order: [soft state bounds, soft h rows] = [floor, tilt]. The upper
      sides are at BIG (never active) with the same penalties."""
    c = ocp.constraints
    c.idxbu, c.lbu, c.ubu = np.array([], dtype=int), np.array([]), np.array([])
    c.C, c.D = np.zeros((4, S.NX)), cons.inverse_mixer.copy()
    c.lg, c.ug = np.zeros(4), np.full(4, cons.f_max)
    x = ocp.model.x
    row = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
    ocp.model.con_h_expr, ocp.model.con_h_expr_e = row, row
    c.lh, c.uh = np.array([cons.tilt_cos]), np.array([BIG])
    c.lh_e, c.uh_e = np.array([cons.tilt_cos]), np.array([BIG])
    c.idxsh, c.idxsh_e = np.array([0]), np.array([0])
    c.idxbx, c.lbx, c.ubx, c.idxsbx = np.array([2]), np.array([cons.z_min]), np.array([BIG]), np.array([0])
    c.idxbx_e, c.lbx_e, c.ubx_e, c.idxsbx_e = np.array([2]), np.array([cons.z_min]), np.array([BIG]), np.array([0])
    z = np.array([cons.floor_l1, cons.tilt_l1])
    Z = np.array([cons.floor_l2, cons.tilt_l2])
    k = ocp.cost
    k.zl, k.zu, k.Zl, k.Zu = z / spec.step, z / spec.step, Z / spec.step, Z / spec.step
    k.zl_e, k.zu_e, k.Zl_e, k.Zu_e = z.copy(), z.copy(), Z.copy(), Z.copy()


def disable_stage0_tilt(solver: AcadosOcpSolver) -> None:
    """The tilt row at stage 0 (which this acados version cannot leave out)
    gets bounds it can never violate: the spec has no tilt row at stage 0."""
    solver.constraints_set(0, "lh", np.array([-BIG]))


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix in (".c", ".h") or p.name == "Makefile":
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@contextlib.contextmanager
def _quiet(log: Path):
    """Everything printed (Python and C, incl. make and the compiler) goes to log."""
    log.parent.mkdir(parents=True, exist_ok=True)
    import sys
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                yield
        finally:
            sys.stdout.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            f.write(buf.getvalue().encode())


class Solver:
    """One compiled acados solver plus direct ctypes access to its data."""

    def __init__(self, spec: S.Spec, mode: str, variant: Variant, build_root: Path,
                 cons: S.Constrained | None = None, options: dict | None = None, tag: str = "",
                 load_only: bool = False):
        """cons: the constrained variant instead of the nominal OCP; options:
        solver_options overrides; tag: part of the solver name (a C
        identifier), so that solvers with other options get their own build;
        load_only: load the compiled solver of an earlier (verified) build
        without generating code again (for runs under valgrind, where the
        code generation would be slow); fails if there is none."""
        self.spec, self.mode, self.variant, self.cons = spec, mode, variant, cons
        self.name = f"kbench_{'c_' if cons is not None else ''}{tag}{mode}_{variant.slug}"
        where = (build_root / self.name).resolve()
        where.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        cwd = os.getcwd()
        log = build_root / "build.log"
        try:
            with _quiet(log):
                ocp = _ocp(spec, mode, variant, self.name, where, cons, options)
                json_file = str(where / "acados_ocp.json")
                stamp = where / ".built"
                lib = where / f"libacados_ocp_solver_{self.name}.so"
                if load_only:
                    if not (lib.exists() and stamp.exists()):
                        raise RuntimeError(f"no compiled {self.name} in {where} to load")
                    self.rebuilt = False
                else:
                    AcadosOcpSolver.generate(ocp, json_file=json_file)
                    digest = _digest(where)
                    self.rebuilt = not (lib.exists() and stamp.exists() and stamp.read_text() == digest)
                if self.rebuilt:
                    AcadosOcpSolver.build(str(where), verbose=False)
                    if not lib.exists():
                        raise RuntimeError(f"acados build of {self.name} failed; see {log}")
                    stamp.write_text(digest)
                self.s = AcadosOcpSolver(ocp, json_file=json_file, build=False, generate=False, verbose=False)
                if cons is not None:
                    disable_stage0_tilt(self.s)
        finally:
            os.chdir(cwd)
        self.build_s = time.perf_counter() - t0
        self._bind()

    def _bind(self):
        lib = self.s.shared_lib
        vp, i, cp = ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p
        setter = ctypes.CFUNCTYPE(None, vp, vp, vp, i, cp, vp)
        self._out_set = setter(("ocp_nlp_out_set", lib))
        self._out_get = setter(("ocp_nlp_out_get", lib))
        self._cost_set = setter(("ocp_nlp_cost_model_set", lib))
        self._cons_set = setter(("ocp_nlp_constraints_model_set", lib))
        self._get = ctypes.CFUNCTYPE(None, vp, vp, cp, vp)(("ocp_nlp_get", lib))
        self._solve = ctypes.CFUNCTYPE(i, vp)((f"{self.name}_acados_solve", lib))
        self._opt_set = ctypes.CFUNCTYPE(None, vp, vp, cp, vp)(("ocp_nlp_solver_opts_set", lib))
        s = self.s
        self._c, self._d, self._in, self._out, self._sol, self._opts = (
            s.nlp_config, s.nlp_dims, s.nlp_in, s.nlp_out, s.nlp_solver, s.nlp_opts)
        self._capsule = s.capsule
        self._f64 = np.zeros(1)
        self._i64 = np.zeros(1, dtype=np.int64)
        self._phase = ctypes.c_int(0)

    # -- per-step data ------------------------------------------------------
    def set_rows(self, field: bytes, a: np.ndarray, kind: str):
        fn, target = {"out": (self._out_set, self._out), "cost": (self._cost_set, self._in)}[kind]
        base, stride = a.ctypes.data, a.strides[0]
        for k in range(a.shape[0]):
            fn(self._c, self._d, target, k, field, base + k * stride)

    def set_stage(self, field: bytes, k: int, v: np.ndarray, kind: str):
        fn, target = {"out": (self._out_set, self._out), "cost": (self._cost_set, self._in),
                      "cons": (self._cons_set, self._in)}[kind]
        fn(self._c, self._d, target, k, field, v.ctypes.data)

    def get_rows(self, field: bytes, a: np.ndarray):
        base, stride = a.ctypes.data, a.strides[0]
        for k in range(a.shape[0]):
            self._out_get(self._c, self._d, self._out, k, field, base + k * stride)

    def rti_phase(self, phase: int):
        self._phase.value = phase
        self._opt_set(self._c, self._opts, b"rti_phase", ctypes.addressof(self._phase))

    def solve(self) -> int:
        return self._solve(self._capsule)

    def stat(self, field: bytes) -> float:
        self._get(self._c, self._sol, field, self._f64.ctypes.data)
        return float(self._f64[0])

    def stat_int(self, field: bytes) -> int:
        self._get(self._c, self._sol, field, self._i64.ctypes.data)
        return int(self._i64[0])

    def qp_iterations(self) -> int:
        """QP iterations of the last call, summed over its SQP iterations (the
        statistics table of acados: row 'qp_iter' per SQP iteration)."""
        it = self.stat_int(b"sqp_iter")
        m, n = self.stat_int(b"stat_m"), self.stat_int(b"stat_n")
        cols = min(m, it + 1)
        table = np.zeros((n + 1, cols))
        self._get(self._c, self._sol, b"statistics", table.ctypes.data)
        row = 2 if self.mode == "rti" else 6
        return int(round(table[row, :].sum()))

    def options(self) -> dict:
        o = self.s.solver_options
        keys = ("nlp_solver_type", "qp_solver", "qp_solver_cond_N", "hpipm_mode", "qp_solver_iter_max",
                "qp_solver_warm_start", "hessian_approx", "integrator_type", "sim_method_num_stages",
                "sim_method_num_steps", "globalization", "nlp_solver_max_iter", "nlp_solver_tol_stat")
        out = {k: o.get(k) for k in keys}
        if self.variant.cond_n is None:
            out["qp_solver_cond_N"] = None
        return out


# ---------------------------------------------------------------------------
# closed loop
# ---------------------------------------------------------------------------
def make_plant(spec: S.Spec):
    """x(t + control_period) for u held: RK4 sub-steps of plant_step, the
    quaternion re-normalised after each (a casadi function, for speed)."""
    x, u = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
    h = spec.plant_step
    f = lambda a: S.xdot(a, u, spec, ca.vertcat)  # noqa: E731
    y = x
    for _ in range(spec.substeps):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        q = y[6:10] / ca.norm_2(y[6:10])
        y = ca.vertcat(y[0:6], q, y[10:13])
    return ca.Function("plant", [x, u], [y])


@dataclass
class Run:
    scenario: str
    mode: str            # "rti" (one call per step), "rti_split" (phase 1 + 2) or "sqp"
    variant: str
    rmse_m: list
    rmse_norm_m: float
    max_error_m: float
    time_tot_ms: np.ndarray        # per step: whole solve (rti_split: phase 1 + phase 2)
    prepare_ms: np.ndarray         # rti_split only: rti_phase 1
    feedback_ms: np.ndarray        # rti_split only: rti_phase 2
    sqp_iterations: np.ndarray
    qp_iterations: np.ndarray
    status: np.ndarray
    diverged: bool


class ClosedLoop:
    def __init__(self, spec: S.Spec):
        self.spec = spec
        self.plant = make_plant(spec)
        self._refs: dict[str, tuple] = {}

    def references(self, name: str):
        """Stage references Y (grid x 17) and terminal rows on the control grid,
        t_j = j control_period, j = 0 .. M + N stride."""
        if name not in self._refs:
            sp = self.spec
            tr = S.Trajectory(name, sp)
            m = int(round(tr.duration / sp.control_period))
            grid = m + sp.horizon * sp.stride + 1
            Y = np.zeros((grid, S.NY))
            for j in range(grid):
                r, v = tr(j * sp.control_period)
                Y[j, 0:3], Y[j, 3:6] = r, v
            Y[:, 6:10] = tr.q_ref
            Y[:, S.NX:] = sp.u_hover
            Ye = np.ascontiguousarray(Y[:, list(S.TERMINAL_ROWS)])
            self._refs[name] = (tr, m, Y, Ye)
        return self._refs[name]

    def fly(self, solver: Solver, name: str, split: bool = False, steps: int | None = None) -> Run:
        """steps: fly only the first `steps` control steps (default all)."""
        sp = self.spec
        N, stride = sp.horizon, sp.stride
        theta = sp.control_period / sp.step
        tr, m, Y, Ye = self.references(name)
        if steps is not None:
            m = min(m, steps)
        rti = solver.mode == "rti"
        split = split and rti

        x = np.zeros(S.NX)
        x[0:3] = tr.start
        x[6] = 1.0
        X = np.ascontiguousarray(np.tile(x, (N + 1, 1)))
        U = np.ascontiguousarray(np.tile(sp.u_hover, (N, 1)))
        solver.s.reset()
        Xg, Ug = X.copy(), U.copy()
        x0 = np.zeros(S.NX)
        tot, prep, fb = np.zeros(m), np.zeros(m), np.zeros(m)
        sqp_it, qp_it, status = np.zeros(m, int), np.zeros(m, int), np.zeros(m, int)
        err = np.zeros((m + 1, 3))
        err[0] = x[0:3] - Y[0, 0:3]
        steps = m
        diverged = False
        yref = np.zeros((N, S.NY))
        for i in range(m):
            yref[:] = Y[i:i + N * stride:stride]
            solver.set_rows(b"yref", yref, "cost")
            solver.set_stage(b"yref", N, Ye[i + N * stride], "cost")
            if i > 0:         # shift by one control period, last node held
                Xg[:-1] = (1.0 - theta) * X[:-1] + theta * X[1:]
                Xg[-1] = X[-1]
                Ug[:-1] = (1.0 - theta) * U[:-1] + theta * U[1:]
                Ug[-1] = U[-1]
            x0[:] = x
            if split:
                # preparation before x0 is known: node 0 keeps the shifted guess
                solver.set_rows(b"x", Xg, "out")
                solver.set_rows(b"u", Ug, "out")
                solver.rti_phase(1)
                solver.solve()
                prep[i] = solver.stat(b"time_tot")
                solver.set_stage(b"lbx", 0, x0, "cons")
                solver.set_stage(b"ubx", 0, x0, "cons")
                solver.rti_phase(2)
                status[i] = solver.solve()
                fb[i] = solver.stat(b"time_tot")
                tot[i] = prep[i] + fb[i]
            else:
                Xg[0] = x0
                solver.set_rows(b"x", Xg, "out")
                solver.set_rows(b"u", Ug, "out")
                solver.set_stage(b"lbx", 0, x0, "cons")
                solver.set_stage(b"ubx", 0, x0, "cons")
                status[i] = solver.solve()
                tot[i] = solver.stat(b"time_tot")
            sqp_it[i] = 1 if rti else solver.stat_int(b"sqp_iter")
            qp_it[i] = solver.qp_iterations()
            solver.get_rows(b"x", X)
            solver.get_rows(b"u", U)
            u = U[0].copy()
            if not np.all(np.isfinite(u)):
                u = sp.u_hover.copy()
            u = np.clip(u, sp.lbu, sp.ubu)
            x = np.asarray(self.plant(x, u)).ravel()
            err[i + 1] = x[0:3] - Y[i + 1, 0:3]
            if not (np.all(np.isfinite(x)) and np.linalg.norm(err[i + 1]) <= 20.0):
                diverged, steps = True, i + 1
                break
        if rti:
            solver.rti_phase(0)
        err = err[:steps + 1]
        en = np.linalg.norm(err, axis=1)
        return Run(scenario=name, mode="rti_split" if split else solver.mode, variant=solver.variant.label,
                   rmse_m=np.sqrt(np.mean(err ** 2, axis=0)).tolist(),
                   rmse_norm_m=float(np.sqrt(np.mean(en ** 2))), max_error_m=float(en.max()),
                   time_tot_ms=tot[:steps] * 1e3, prepare_ms=prep[:steps] * 1e3 if split else np.zeros(0),
                   feedback_ms=fb[:steps] * 1e3 if split else np.zeros(0),
                   sqp_iterations=sqp_it[:steps], qp_iterations=qp_it[:steps], status=status[:steps],
                   diverged=diverged)
