"""Instructions per control step, kestrel and acados, the same closed loop (run via ./run instructions).

A clock on a shared VM moves by tens of percent between runs; the number of
instructions a solver executes for a given closed loop does not (it is the
same program on the same data). This counts them with callgrind
(`valgrind --tool=callgrind`, event Ir = instructions executed), with
collection switched on only inside the solver calls:

* kestrel: `examples/solver_instructions.rs` flies the closed loop of
  `kestrel track <scenario> --plant rk4` (bit for bit the same RMSE and
  iterations) with the solver calls in two never-inlined functions,
  `solver_prepare` (RTI preparation) and `solver_feedback` (RTI feedback or
  SQP to convergence); callgrind runs with `--collect-atstart=no` and
  `--toggle-collect` on those two.
* acados: the closed loop of `acados_nmpc.py` in Python, under callgrind with
  `--toggle-collect='kbench_*_acados_solve'`: only the generated
  `<solver>_acados_solve` and what it calls (libacados, HPIPM, BLASFEO, the
  CasADi functions) are counted, never the Python interpreter, numpy or the
  plant. Every solver has its own name, so one process flies all QP variants
  of both modes and OCPs for one scenario and callgrind_annotate's inclusive
  cost of each `<solver>_acados_solve` is that solver's count. RTI is one
  `solve()` per step (rti_phase 0: preparation and feedback in one call).

Both sides fly the first `--ir-steps` control steps (default 50, the cold
first step included) from the same start; Ir per step = counted Ir / steps.
acados is compared at its best by this measure: the variant with the fewest
instructions among those whose closed-loop RMSE over the flown steps is
within 1 % of the default variant's.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.dont_write_bytecode = True
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

KESTREL_TOGGLES = ("solver_instructions::solver_prepare", "solver_instructions::solver_feedback")
# acados_solve of the generated solver ends in a tail call (jmp) to
# ocp_nlp_solve, which callgrind sees as leaving it: the toggle is on
# libacados' ocp_nlp_solve (everything a solve() does, from the generated wrapper on).
ACADOS_TOGGLES = ("ocp_nlp_solve",)
RMSE_REL_TOL, RMSE_ABS_TOL = 0.01, 1e-9


def log(msg: str):
    print(msg, file=sys.stderr, flush=True)


def callgrind(cmd: list[str], toggles, out: Path, extra=()) -> None:
    vg = ["valgrind", "--tool=callgrind", "--collect-atstart=no", f"--callgrind-out-file={out}", *extra]
    vg += [f"--toggle-collect={t}" for t in toggles]
    p = subprocess.run(vg + cmd, capture_output=True, text=True)
    if p.returncode != 0 or not out.exists():
        raise SystemExit(f"callgrind failed ({p.returncode}): {' '.join(vg + cmd)}\n{p.stderr[-3000:]}")


def inclusive(out: Path, functions) -> dict[str, int]:
    """Inclusive Ir of each function (callgrind_annotate --inclusive=yes): the
    largest count on a line naming it (the other lines are parts of it)."""
    text = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", str(out)],
                          capture_output=True, text=True, check=True).stdout
    got = {f: 0 for f in functions}
    for line in text.splitlines():
        m = re.match(r"^\s*([\d,]+)\s", line)
        if not m:
            continue
        for f in functions:
            if re.search(r"[:\s]" + re.escape(f) + r"(\s|$)", line):
                got[f] = max(got[f], int(m.group(1).replace(",", "")))
    return got


def total_collected(out: Path) -> int:
    for line in out.read_text().splitlines():
        if line.startswith("totals:") or line.startswith("summary:"):
            return int(line.split()[1])
    raise SystemExit(f"no totals in {out}")


# ---------------------------------------------------------------------------
# kestrel
# ---------------------------------------------------------------------------
def kestrel_ir(example: Path, spec: Path, scenario: str, mode: str, ocp: str, steps: int, tmp: Path) -> dict:
    out = tmp / f"cg.kestrel.{ocp}.{scenario}.{mode}"
    cmd = [str(example), "--spec", str(spec), "--scenario", scenario, "--mode", mode, "--ocp", ocp,
           "--steps", str(steps)]
    # the closed loop's own output (steps, RMSE, iterations), from a native run
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr}")
    info = json.loads(p.stdout)
    callgrind(cmd, KESTREL_TOGGLES, out)
    parts = inclusive(out, KESTREL_TOGGLES)
    total = total_collected(out)
    n = info["steps"]
    r = {"ir_per_step": total / n, "steps": n, "rmse_norm_m": info["rmse_norm_m"],
         "sqp_iterations_mean": info["sqp_iterations_mean"], "qp_iterations_mean": info["qp_iterations_mean"],
         "failed_steps": info["failed_steps"]}
    if mode == "rti":
        r["prepare_ir_per_step"] = parts[KESTREL_TOGGLES[0]] / n
        r["feedback_ir_per_step"] = parts[KESTREL_TOGGLES[1]] / n
    out.unlink()
    return r


# ---------------------------------------------------------------------------
# acados: the worker runs under callgrind, one process per scenario
# ---------------------------------------------------------------------------
def acados_worker(args) -> int:
    """Under callgrind: loads every solver once and flies each on every
    scenario; after each flight os.getloadavg() (a libc function nothing else
    here calls) makes callgrind dump and zero its counters (--dump-before),
    so dump k holds flight k alone."""
    import numpy as np
    import acados_nmpc as A
    import spec as S
    spec = S.load(args.spec)
    cons = S.load_constrained(args.constrained, spec)
    loop = A.ClosedLoop(spec)
    build_root = args.work.resolve() / "build"
    out = []
    os.getloadavg()      # dump 1: nothing (collection is off until the first solve)
    for ocp in args.ocps.split(","):
        for mode in args.modes.split(","):
            for v in A.variants(spec):
                s = A.Solver(spec, mode, v, build_root, cons if ocp == "constrained" else None,
                             tag=args.tag, load_only=True)
                for sc in args.scenarios.split(","):
                    r = loop.fly(s, sc, steps=args.steps)
                    os.getloadavg()
                    out.append({"ocp": ocp, "scenario": sc, "mode": mode, "variant": v.label, "solver": s.name,
                                "steps": int(r.time_tot_ms.size), "rmse_norm_m": r.rmse_norm_m,
                                "sqp_iterations_mean": float(r.sqp_iterations.mean()),
                                "qp_iterations_mean": float(r.qp_iterations.mean()),
                                "status_nonzero_steps": int(np.count_nonzero(r.status)), "diverged": r.diverged})
    args.result.write_text(json.dumps(out))
    return 0


def build_acados(spec, cons, ocps, modes, build_root: Path, tag: str = "") -> None:
    """Generates and compiles (or verifies the cache of) every solver, natively."""
    import acados_nmpc as A
    for ocp in ocps:
        for mode in modes:
            for v in A.variants(spec):
                A.Solver(spec, mode, v, build_root, cons if ocp == "constrained" else None, tag=tag)


def acados_ir(python: str, spec: Path, constrained: Path, work: Path, scenarios, ocps, modes, steps: int,
              tmp: Path, tag: str = "") -> list[dict]:
    out = tmp / "cg.acados"
    result = tmp / "acados.json"
    cmd = [python, str(Path(__file__).resolve()), "--worker", "--spec", str(spec), "--constrained", str(constrained),
           "--work", str(work), "--scenarios", ",".join(scenarios), "--ocps", ",".join(ocps),
           "--modes", ",".join(modes), "--steps", str(steps), "--result", str(result), "--tag", tag]
    callgrind(cmd, ACADOS_TOGGLES, out, ["--dump-before=getloadavg"])
    runs = json.loads(result.read_text())
    dumps = sorted(tmp.glob("cg.acados.*"), key=lambda p: int(p.name.rsplit(".", 1)[1]))
    if len(dumps) != len(runs) + 1:
        raise SystemExit(f"callgrind wrote {len(dumps)} dumps for {len(runs)} acados flights")
    if total_collected(dumps[0]) != 0:
        raise SystemExit("callgrind counted instructions outside the acados solve calls")
    for r, d in zip(runs, dumps[1:]):
        r["ir_per_step"] = total_collected(d) / r["steps"]
    for p in tmp.glob("cg.acados*"):
        p.unlink()
    result.unlink()
    return runs


def best_acados(runs: list[dict]) -> tuple[dict, dict]:
    """(default variant, fewest instructions among those with the default's RMSE)."""
    default = runs[0]
    ok = [r for r in runs if not r["diverged"] and abs(r["rmse_norm_m"] - default["rmse_norm_m"])
          <= RMSE_REL_TOL * default["rmse_norm_m"] + RMSE_ABS_TOL]
    return default, min(ok, key=lambda r: r["ir_per_step"])


def measure(args, spec, cons, ocps, scenarios, modes, tag: str = "") -> dict:
    """Everything for one spec: rows keyed (ocp, scenario, mode)."""
    if shutil.which("valgrind") is None or shutil.which("callgrind_annotate") is None:
        raise SystemExit("instructions: valgrind (callgrind) is not installed")
    if args.example is None or not args.example.exists():
        raise SystemExit(f"instructions: no kestrel example binary at {args.example}")
    work = args.work.resolve()
    build_acados(spec, cons, ocps, modes, work / "build", tag)
    tmp = Path(tempfile.mkdtemp(prefix="kbench-ir-", dir=work))
    n_flights = len(ocps) * len(modes) * len(scenarios) * 6
    log(f"instructions: acados under callgrind ({n_flights} closed loops of {args.ir_steps} steps, one process)")
    a_runs = acados_ir(sys.executable, spec.path, cons.path, work, scenarios, ocps, modes, args.ir_steps, tmp, tag)
    rows = {}
    for ocp in ocps:
        for sc in scenarios:
            for mode in modes:
                k = kestrel_ir(args.example, spec.path, sc, mode, ocp, args.ir_steps, tmp)
                group = [r for r in a_runs if r["ocp"] == ocp and r["mode"] == mode and r["scenario"] == sc]
                default, best = best_acados(group)
                row = {"kestrel": k, "acados_best": best, "acados_default": default, "acados_variants": group,
                       "ratio": k["ir_per_step"] / best["ir_per_step"],
                       "ratio_default": k["ir_per_step"] / default["ir_per_step"]}
                rows[(ocp, sc, mode)] = row
                log(f"instructions {ocp} {sc} {mode}: kestrel {k['ir_per_step'] / 1e6:.3f} M/step, acados "
                    f"{best['ir_per_step'] / 1e6:.3f} M/step ({best['variant']}), ratio {row['ratio']:.2f}")
    shutil.rmtree(tmp, ignore_errors=True)
    return rows


def table(rows: dict) -> str:
    L = ["| OCP | scenario | mode | kestrel M instr/step (prepare + feedback) | acados M instr/step, best | "
         "ratio kestrel / acados best | acados M instr/step, default | ratio to default | acados best variant | "
         "RMSE mm kestrel / acados |",
         "|---|---|---|---|---:|---:|---:|---:|---|---|"]
    for (ocp, sc, mode), r in rows.items():
        k, b, d = r["kestrel"], r["acados_best"], r["acados_default"]
        kk = f"{k['ir_per_step'] / 1e6:.3f}"
        if mode == "rti":
            kk += f" ({k['prepare_ir_per_step'] / 1e6:.3f} + {k['feedback_ir_per_step'] / 1e6:.3f})"
        L.append(f"| {ocp} | {sc} | {mode} | {kk} | {b['ir_per_step'] / 1e6:.3f} | {r['ratio']:.2f} | "
                 f"{d['ir_per_step'] / 1e6:.3f} | {r['ratio_default']:.2f} | {b['variant']} | "
                 f"{k['rmse_norm_m'] * 1e3:.4f} / {b['rmse_norm_m'] * 1e3:.4f} |")
    return "\n".join(L)


def geomean(xs) -> float:
    return math.exp(sum(math.log(x) for x in xs) / len(xs))


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--ir-steps", type=int, default=50,
                    help="control steps flown under callgrind per closed loop (default 50)")
    ap.add_argument("--example", type=Path, help="target/release/examples/solver_instructions (run passes it)")


def _worker_main(argv) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", action="store_true")
    for a in ("--spec", "--constrained", "--work", "--result"):
        ap.add_argument(a, type=Path, required=True)
    for a in ("--scenarios", "--ocps", "--modes"):
        ap.add_argument(a, required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--tag", default="")
    return acados_worker(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
