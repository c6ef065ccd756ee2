"""kestrel vs acados on the benchmark closed loops, side by side (run via ./run).

For the nominal OCP (quadrotor.toml) and/or its constrained variant
(constrained.toml: rotor polytope, soft tilt limit, soft floor), `--ocp`:
1. builds acados solvers (SQP_RTI and/or SQP) for every QP variant;
2. screening: flies every variant on the chosen scenarios and keeps, per
   OCP and mode, the fastest variant (geometric mean over scenarios of the median
   p50 of acados time_tot) whose closed-loop RMSE equals the default
   variant's within 1 % on every scenario;
3. timed runs: per repeat, scenario and mode, one `kestrel track` run and
   one acados run (for RTI also the prepare/feedback split run), kestrel
   first on even repeats and acados first on odd ones, so that machine drift
   hits both;
4. aggregates per scenario and mode (median over repeats of each run's p50
   and p99, mean of the means; the p50 ratio as the median over the pairs,
   beside the ratio of the medians, of the fastest runs and the median over
   the pairs that ran in one speed phase by the speed probes timed around
   each pair), prints a Markdown table, writes JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

sys.dont_write_bytecode = True
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import acados_nmpc as A  # noqa: E402
import instructions as I  # noqa: E402
import spec as S  # noqa: E402

SCHEMA = "kestrel-vs-acados/1"
RMSE_REL_TOL = 0.01       # "same closed-loop RMSE": within 1 % of the default variant's
RMSE_ABS_TOL = 1e-9       # m, so that a zero RMSE does not demand bit equality


def log(msg: str):
    print(msg, file=sys.stderr, flush=True)


def stats(a) -> dict:
    a = np.asarray(a, float)
    if a.size == 0:
        return {}
    return {"min": float(a.min()), "mean": float(a.mean()), "std": float(a.std()),
            "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}


def sh(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def cpu_model() -> str:
    for line in sh(["lscpu"]).splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_flags() -> dict:
    """The instruction-set extensions that matter here (BLASFEO in the wheel uses AVX2 and FMA)."""
    flags = set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        pass
    return {f: f in flags for f in ("avx2", "fma", "avx512f")}


def system_info(repo: Path) -> dict:
    lscpu = dict(line.split(":", 1) for line in sh(["lscpu"]).splitlines() if ":" in line)
    return {"cpu_model": cpu_model(), "cpus": os.cpu_count(), "cpu_flags": cpu_flags(),
            "hypervisor": lscpu.get("Hypervisor vendor", "").strip() or None,
            "kernel": platform.release(), "python": platform.python_version(),
            "numpy": version("numpy"), "casadi": version("casadi"),
            "comma_deps_acados": version("comma-deps-acados"),
            "cc": sh(["cc", "--version"]).splitlines()[0] if sh(["cc", "--version"]) else None,
            "rustc": sh(["rustc", "--version"]) or None,
            "kestrel_commit": sh(["git", "-C", str(repo), "describe", "--always", "--dirty"]) or None,
            "loadavg_start": list(os.getloadavg())}


# ---------------------------------------------------------------------------
# kestrel side
# ---------------------------------------------------------------------------
class Kestrel:
    def __init__(self, binary: Path, spec_path: Path, qp: str, tmp: Path):
        self.binary, self.spec_path, self.qp, self.tmp = binary, spec_path, qp, tmp
        self.count = 0

    def fly(self, scenario: str, mode: str, ocp: str = "nominal") -> dict:
        self.count += 1
        out = self.tmp / f"k{self.count}"
        js = self.tmp / f"k{self.count}.json"
        cmd = [str(self.binary), "--spec", str(self.spec_path), "track", scenario, "--solver", mode,
               "--plant", "rk4", "--qp", self.qp, "--ocp", ocp, "--json", str(js), "--no-plots", "--out", str(out)]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0 or not js.exists():
            raise SystemExit(f"kestrel failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr.strip()}")
        d = json.loads(js.read_text())
        shutil.rmtree(out, ignore_errors=True)
        js.unlink()
        if isinstance(d, list):
            d = d[0]
        need = ("rmse_m", "rmse_norm_m", "solve_ms", "sqp_iterations", "qp_iterations", "qp_engine")
        missing = [k for k in need if k not in d] + (["prepare_ms", "feedback_ms"] if mode == "rti" and not (
            d.get("prepare_ms") and d.get("feedback_ms")) else [])
        if missing:
            raise SystemExit(f"kestrel track --json lacks {', '.join(missing)}")
        return d


def kestrel_record(d: dict) -> dict:
    r = {"rmse_m": d["rmse_m"], "rmse_norm_m": d["rmse_norm_m"], "solve_ms": d["solve_ms"],
         "sqp_iterations_mean": d["sqp_iterations"]["mean"], "qp_iterations_mean": d["qp_iterations"]["mean"],
         "qp_iterations_max": d["qp_iterations"]["max"], "failed_steps": d.get("failed_steps"),
         "max_iteration_steps": d.get("max_iteration_steps"), "qp_engine": d["qp_engine"]}
    if d.get("prepare_ms"):
        r["prepare_ms"], r["feedback_ms"] = d["prepare_ms"], d["feedback_ms"]
    return r


def acados_record(run: A.Run, split: A.Run | None = None) -> dict:
    bad = {int(s): int(n) for s, n in zip(*np.unique(run.status, return_counts=True)) if s != 0}
    r = {"variant": run.variant, "rmse_m": run.rmse_m, "rmse_norm_m": run.rmse_norm_m,
         "solve_ms": stats(run.time_tot_ms), "sqp_iterations_mean": float(run.sqp_iterations.mean()),
         "qp_iterations_mean": float(run.qp_iterations.mean()), "qp_iterations_max": int(run.qp_iterations.max()),
         "status_nonzero": bad, "diverged": run.diverged}
    if split is not None:
        r["prepare_ms"], r["feedback_ms"] = stats(split.prepare_ms), stats(split.feedback_ms)
        r["split_solve_ms"] = stats(split.time_tot_ms)
        r["split_rmse_m"] = split.rmse_m
        r["split_qp_iterations_mean"] = float(split.qp_iterations.mean())
    return r


# ---------------------------------------------------------------------------
# aggregation and output
# ---------------------------------------------------------------------------
def combine(series: list[dict]) -> dict:
    """Over repeats: median (and min, max) of the per-run p50, median of the
    per-run p99, mean of the means, largest max."""
    if not series or not all(series):
        return {}
    return {"p50": float(np.median([s["p50"] for s in series])),
            "p50_min": float(min(s["p50"] for s in series)), "p50_max": float(max(s["p50"] for s in series)),
            "p99": float(np.median([s["p99"] for s in series])),
            "mean": float(np.mean([s["mean"] for s in series])),
            "max": float(max(s["max"] for s in series)),
            "runs": len(series), "steps_per_run": series[0]["n"]}


def aggregate(k_runs: list[dict], a_runs: list[dict], mode: str) -> dict:
    k, a = combine([r["solve_ms"] for r in k_runs]), combine([r["solve_ms"] for r in a_runs])
    out = {"kestrel_ms": k, "acados_ms": a, "ratio_p50": k["p50"] / a["p50"],
           "ratio_p99": k["p99"] / a["p99"],
           "kestrel_qp_iterations": float(np.mean([r["qp_iterations_mean"] for r in k_runs])),
           "acados_qp_iterations": float(np.mean([r["qp_iterations_mean"] for r in a_runs])),
           "kestrel_sqp_iterations": float(np.mean([r["sqp_iterations_mean"] for r in k_runs])),
           "acados_sqp_iterations": float(np.mean([r["sqp_iterations_mean"] for r in a_runs])),
           "kestrel_rmse_m": k_runs[0]["rmse_m"], "acados_rmse_m": a_runs[0]["rmse_m"],
           "kestrel_rmse_norm_m": k_runs[0]["rmse_norm_m"], "acados_rmse_norm_m": a_runs[0]["rmse_norm_m"],
           "acados_variant": a_runs[0]["variant"], "kestrel_qp_engine": k_runs[0]["qp_engine"]}
    out["acados_nonzero_status_steps"] = int(sum(sum(r["status_nonzero"].values()) for r in a_runs))
    out["kestrel_failed_steps"] = int(sum(r["failed_steps"] or 0 for r in k_runs))
    out["kestrel_max_iteration_steps"] = int(sum(r["max_iteration_steps"] or 0 for r in k_runs))
    if mode == "rti":
        for who, runs in (("kestrel", k_runs), ("acados", a_runs)):
            out[f"{who}_prepare_ms"] = combine([r["prepare_ms"] for r in runs])
            out[f"{who}_feedback_ms"] = combine([r["feedback_ms"] for r in runs])
        # acados at its best: the faster (p50) of one solve() per step and the
        # split prepare + feedback; both are kept
        out["acados_one_call_ms"] = a
        out["acados_split_total_ms"] = combine([r["split_solve_ms"] for r in a_runs])
        if out["acados_split_total_ms"]["p50"] < a["p50"]:
            out["acados_ms"] = a = out["acados_split_total_ms"]
            out["acados_rti_timing"] = "split: rti_phase 1 + rti_phase 2"
        else:
            out["acados_rti_timing"] = "one call: rti_phase 0"
        out["ratio_p50"], out["ratio_p99"] = k["p50"] / a["p50"], k["p99"] / a["p99"]
        out["ratio_feedback_p50"] = out["kestrel_feedback_ms"]["p50"] / out["acados_feedback_ms"]["p50"]
    # Each kestrel run with the acados run flown next to it: this VM runs in
    # phases of seconds to minutes in which all code is ~1.7x slower, and a
    # pair mostly shares its phase while the two medians need not.
    split = out.get("acados_rti_timing", "").startswith("split")
    pairs = [kr["solve_ms"]["p50"] / (ar["split_solve_ms"] if split else ar["solve_ms"])["p50"]
             for kr, ar in zip(k_runs, a_runs)]
    out["ratio_p50_pairs"] = pairs
    out["ratio_p50_of_medians"] = out["ratio_p50"]
    out["ratio_p50"] = float(np.median(pairs))
    # the least disturbed run of each side (Python's timeit argues the same way):
    # both taken in the VM's fast phase when each side had one
    out["ratio_p50_fastest_runs"] = k["p50_min"] / a["p50_min"]
    # the timing goals, for reading the table at a glance
    goals = {"ratio_p50_le_1": out["ratio_p50"] <= 1.0, "ratio_p50_le_0.5": out["ratio_p50"] <= 0.5,
             "p99_le_acados": k["p99"] <= a["p99"]}
    if mode == "rti":
        goals["ratio_feedback_p50_le_0.5"] = out["ratio_feedback_p50"] <= 0.5
    out["goals"] = goals
    return out


def speed_probe_ms() -> float:
    """The machine's present speed: the fastest of three timings of a fixed
    pure-Python loop (about 3 ms each). VMs can run in phases of seconds to
    minutes in which all code is much slower; probes before, between and
    after a pair's two runs tell whether both ran in the same phase."""
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        x = 0
        for i in range(100_000):
            x += i
        best = min(best, time.perf_counter() - t)
    return best * 1e3


# A probe this much slower than the run's fastest one is in a slow phase. The
# phases seen on the 2-CPU VMs differ by about 1.7x and fast probes spread up
# to about 1.45x, so the cut sits between; a machine with milder phases needs
# a lower one.
PHASE_SLOW = 1.5


def phase_matched(pairs: list[float], probes: list[list[float]], fastest: float) -> dict:
    """The pairs whose three probes all saw the same phase (all fast or all
    slow, against the fastest probe of the whole run), and their median
    ratio."""
    phases = [{p > PHASE_SLOW * fastest for p in pr} for pr in probes]
    kept = [r for r, ph in zip(pairs, phases) if len(ph) == 1]
    return {"phase_matched_pairs": len(kept), "phase_slow_pairs": sum(ph == {True} for ph in phases),
            "ratio_p50_phase_matched": float(np.median(kept)) if kept else None}


def fmt3(d: dict) -> str:
    """p50 (median over runs, [min - max] of the runs' p50) / p99 / mean."""
    if not d:
        return "-"
    return f"{d['p50']:.3f} [{d['p50_min']:.3f}-{d['p50_max']:.3f}] / {d['p99']:.3f} / {d['mean']:.3f}"


def matched(r: dict) -> str:
    if r.get("ratio_p50_phase_matched") is None:
        return "-"
    return f"{r['ratio_p50_phase_matched']:.2f} ({r['phase_matched_pairs']}, {r['phase_slow_pairs']})"


def table(rows: dict) -> str:
    L = ["| OCP | scenario | mode | kestrel ms p50 [range of runs] / p99 / mean | "
         "acados ms p50 [range of runs] / p99 / mean | ratio p50, median of the pairs [range] | ratio of the p50 medians | "
         "ratio of the fastest runs' p50 | ratio p50, pairs in one speed phase (pairs, slow) | "
         "feedback p50 kestrel / acados (ratio) | prepare p50 kestrel / acados | QP it kestrel / acados | "
         "SQP it kestrel / acados | RMSE mm kestrel / acados | acados QP variant |",
         "|---|---|---|---|---|---:|---:|---:|---|---|---|---|---|---|---|"]
    for (ocp, sc, mode), r in rows.items():
        warn = []
        if r["acados_nonzero_status_steps"]:
            warn.append(f"acados status != 0 in {r['acados_nonzero_status_steps']} steps")
        if r["kestrel_failed_steps"] or r["kestrel_max_iteration_steps"]:
            warn.append(f"kestrel: {r['kestrel_failed_steps']} failed, {r['kestrel_max_iteration_steps']} "
                        "max-iteration steps")
        if warn:
            log(f"warning: {ocp} {sc} {mode}: " + "; ".join(warn))
        if mode == "rti":
            fb = (f"{r['kestrel_feedback_ms']['p50']:.3f} / {r['acados_feedback_ms']['p50']:.3f} "
                  f"({r['ratio_feedback_p50']:.2f})")
            pr = f"{r['kestrel_prepare_ms']['p50']:.3f} / {r['acados_prepare_ms']['p50']:.3f}"
        else:
            fb = pr = "-"
        L.append(f"| {ocp} | {sc} | {mode} | {fmt3(r['kestrel_ms'])} | {fmt3(r['acados_ms'])} | "
                 f"{r['ratio_p50']:.2f} [{min(r['ratio_p50_pairs']):.2f}-{max(r['ratio_p50_pairs']):.2f}] | "
                 f"{r['ratio_p50_of_medians']:.2f} | {r['ratio_p50_fastest_runs']:.2f} | "
                 f"{matched(r)} | "
                 f"{fb} | {pr} | {r['kestrel_qp_iterations']:.2f} / {r['acados_qp_iterations']:.2f} | "
                 f"{r['kestrel_sqp_iterations']:.2f} / {r['acados_sqp_iterations']:.2f} | "
                 f"{r['kestrel_rmse_norm_m'] * 1e3:.3f} / {r['acados_rmse_norm_m'] * 1e3:.3f} | "
                 f"{r['acados_variant']}{' (split)' if r.get('acados_rti_timing', '').startswith('split') else ''} |")
    return "\n".join(L)


def screening_table(screen: dict) -> str:
    L = ["| OCP | mode | acados QP variant | time_tot p50 (ms, geo-mean over scenarios) | "
         "RMSE within 1 % of default | chosen |",
         "|---|---|---|---:|---|---|"]
    for (ocp, mode), d in screen.items():
        for v in d["variants"]:
            L.append(f"| {ocp} | {mode} | {v['variant']} | {v['score_p50_ms']:.3f} | {'yes' if v['same_rmse'] else 'no'} | "
                     f"{'**yes**' if v['variant'] == d['chosen'] else ''} |")
    return "\n".join(L)


def ir_head(args, info: dict) -> str:
    return (f"Instructions per control step (callgrind Ir, counted only inside the solver calls: kestrel's "
            f"prepare + feedback or solve, acados' solve()), mean over the first {args.ir_steps} control steps of "
            f"the same closed loop, in millions. acados: every QP variant flown, 'best' = fewest instructions "
            f"with the default variant's RMSE (within 1 %), 'default' = partial condensing, cond_N = N, BALANCE. "
            f"RTI: acados one solve() per step. Machine-independent up to the instruction set: acados' BLASFEO "
            f"is built for AVX2 (this CPU: {', '.join(k for k, v in info['cpu_flags'].items() if v) or 'none'}), "
            f"kestrel's QP engine and generated C for baseline x86-64 with an AVX2 copy each, picked at run time.")


def ir_json(ir_rows: dict) -> list[dict]:
    return [{"ocp": o, "scenario": sc, "mode": m, **r} for (o, sc, m), r in ir_rows.items()]


def config_json(args, spec, cons, ocps, scenarios, modes) -> dict:
    return {"spec": str(spec.path), "spec_sha256": spec.sha256, "ocps": ocps,
            "constrained": str(cons.path), "constrained_sha256": cons.sha256, "scenarios": scenarios,
            "modes": modes, "repeats": args.repeats, "screen_rounds": args.screen_rounds,
            "kestrel_qp": args.qp, "kestrel_binary": str(args.kestrel), "ir_steps": args.ir_steps,
            "kestrel_instructions_binary": str(args.example) if args.example else None,
            "rmse_tolerance": {"relative": RMSE_REL_TOL, "absolute_m": RMSE_ABS_TOL},
            "horizon": spec.horizon, "step_s": spec.step,
            "control_period_s": spec.control_period, "plant_step_s": spec.plant_step}


# ---------------------------------------------------------------------------
def parse_list(text: str | None, allowed, what: str) -> list[str]:
    if text is None:
        return list(allowed)
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise SystemExit(f"--{what}: unknown {', '.join(bad) or '(empty)'}; choose from {','.join(allowed)}")
    return [x for x in allowed if x in items]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/acados/run", description="kestrel vs acados, side by side")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--only", help="scenarios, comma-separated (line,circle,lemniscate; default all)")
    ap.add_argument("--modes", help="rti,sqp (default both)")
    ap.add_argument("--repeats", type=int, default=10,
                    help="timed kestrel/acados pairs per scenario and mode (default 10)")
    ap.add_argument("--screen-rounds", type=int, default=2,
                    help="flights of every acados QP variant per scenario in the screening (default 2)")
    ap.add_argument("--qp", choices=["riccati", "clarabel"], default="riccati", help="kestrel QP engine (default riccati)")
    ap.add_argument("--ocp", choices=["nominal", "constrained", "both"], default="both",
                    help="the nominal OCP, its constrained variant, or both (default both)")
    ap.add_argument("--quick", action="store_true", help="smoke test: circle, rti, 1 repeat, 1 screening round")
    ap.add_argument("--instructions", action="store_true",
                    help="also count instructions per control step under callgrind (both sides)")
    ap.add_argument("--instructions-only", action="store_true",
                    help="only the instruction counts, no timing (run instructions)")
    I.add_arguments(ap)
    ap.add_argument("--tag", default="", help=argparse.SUPPRESS)   # acados solver names (horizon.py: n<N>_)
    ap.add_argument("--spec", type=Path, required=True, help="benchmark toml (run passes data/benchmark/quadrotor.toml)")
    ap.add_argument("--constrained", type=Path, required=True,
                    help="the constrained variant's toml (run passes data/benchmark/constrained.toml)")
    ap.add_argument("--kestrel", type=Path, required=True, help="the kestrel binary")
    ap.add_argument("--work", type=Path, required=True, help="work folder (builds, logs)")
    args = ap.parse_args(argv)
    if args.quick:
        args.only = args.only or "circle"
        args.modes = args.modes or "rti"
        args.repeats, args.screen_rounds = 1, 1
    if args.repeats < 1 or args.screen_rounds < 1:
        raise SystemExit("--repeats and --screen-rounds must be >= 1")
    scenarios = parse_list(args.only, S.NOMINAL_SCENARIOS, "only")
    modes = parse_list(args.modes, ["rti", "sqp"], "modes")
    ocps = ["nominal", "constrained"] if args.ocp == "both" else [args.ocp]
    repo = HERE.parents[1]
    t_start = time.time()
    spec = S.load(args.spec)
    cons = S.load_constrained(args.constrained, spec)
    work = args.work.resolve()
    build_root = work / "build"
    build_root.mkdir(parents=True, exist_ok=True)
    (build_root / "build.log").write_text("")
    info = system_info(repo)
    log(f"CPU {info['cpu_model']} ({info['cpus']} CPUs), load {info['loadavg_start']}; "
        f"OCP {','.join(ocps)}; scenarios {','.join(scenarios)}; modes {','.join(modes)}; repeats {args.repeats}; kestrel --qp {args.qp}")

    if args.instructions_only:
        ir_rows = I.measure(args, spec, cons, ocps, scenarios, modes, tag=args.tag)
        info["loadavg_end"] = list(os.getloadavg())
        text = ir_head(args, info) + "\n\n" + I.table(ir_rows)
        print(text)
        log(f"done in {time.time() - t_start:.0f} s")
        if args.json:
            res = {"schema": SCHEMA, "system": info, "config": config_json(args, spec, cons, ocps, scenarios, modes),
                   "cpu_model": info["cpu_model"], "instructions": ir_json(ir_rows),
                   "instructions_table_markdown": I.table(ir_rows), "elapsed_s": time.time() - t_start}
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(res, indent=1) + "\n")
            log(f"wrote {args.json}")
        return 0

    # 1. acados solvers, per OCP and mode
    groups = [(ocp, mode) for ocp in ocps for mode in modes]
    solvers: dict[tuple, list[A.Solver]] = {}
    build_s = {}
    for ocp, mode in groups:
        solvers[(ocp, mode)] = []
        for v in A.variants(spec):
            s = A.Solver(spec, mode, v, build_root, cons if ocp == "constrained" else None, tag=args.tag)
            solvers[(ocp, mode)].append(s)
            build_s[s.name] = round(s.build_s, 2)
            log(f"acados {ocp} {mode} {v.label}: {'built' if s.rebuilt else 'cached build'} in {s.build_s:.1f} s")
    loop = A.ClosedLoop(spec)

    # 2. screening, per OCP and mode (the constrained variant gets its own pick)
    screen = {}
    chosen: dict[tuple, A.Solver] = {}
    for group in groups:
        ocp, mode = group
        per = {s.variant.label: {sc: [] for sc in scenarios} for s in solvers[group]}
        rmse = {s.variant.label: {} for s in solvers[group]}
        for rnd in range(args.screen_rounds):
            for sc in scenarios:
                for s in solvers[group]:
                    r = loop.fly(s, sc)
                    per[s.variant.label][sc].append(float(np.percentile(r.time_tot_ms, 50)))
                    rmse[s.variant.label][sc] = r.rmse_norm_m
            log(f"screening {ocp} {mode} round {rnd + 1}: " + ", ".join(
                f"{lab} {np.median([x[-1] for x in per[lab].values()]):.3f}" for lab in per))
        default = solvers[group][0].variant.label
        rows = []
        for s in solvers[group]:
            lab = s.variant.label
            score = math.exp(np.mean([math.log(np.median(per[lab][sc])) for sc in scenarios]))
            same = all(abs(rmse[lab][sc] - rmse[default][sc]) <= RMSE_REL_TOL * rmse[default][sc] + RMSE_ABS_TOL
                       for sc in scenarios)
            rows.append({"variant": lab, "options": s.options(), "score_p50_ms": score, "same_rmse": same,
                         "p50_ms": per[lab], "rmse_norm_m": rmse[lab]})
        best = min((r for r in rows if r["same_rmse"]), key=lambda r: r["score_p50_ms"])
        chosen[group] = next(s for s in solvers[group] if s.variant.label == best["variant"])
        screen[group] = {"default": default, "chosen": best["variant"], "variants": rows,
                         "rounds": args.screen_rounds}
        log(f"acados {ocp} {mode}: chosen {best['variant']} ({best['score_p50_ms']:.3f} ms vs default "
            f"{rows[0]['score_p50_ms']:.3f} ms)")

    # 3. timed, alternating runs
    kes = Kestrel(args.kestrel.resolve(), spec.path, args.qp, Path(tempfile.mkdtemp(prefix="kbench-", dir=work)))
    runs = {(ocp, sc, m): {"kestrel": [], "acados": [], "probes_ms": []}
            for ocp in ocps for sc in scenarios for m in modes}
    for rep in range(args.repeats):
        for ocp in ocps:
            for sc in scenarios:
                for mode in modes:
                    key = (ocp, sc, mode)

                    def kestrel_turn():
                        runs[key]["kestrel"].append(kestrel_record(kes.fly(sc, mode, ocp)))

                    def acados_turn():
                        s = chosen[(ocp, mode)]
                        r = loop.fly(s, sc)
                        split = loop.fly(s, sc, split=True) if mode == "rti" else None
                        runs[key]["acados"].append(acados_record(r, split))
                    turns = (kestrel_turn, acados_turn) if rep % 2 == 0 else (acados_turn, kestrel_turn)
                    probes = [speed_probe_ms()]
                    for t in turns:
                        t()
                        probes.append(speed_probe_ms())
                    runs[key]["probes_ms"].append(probes)
                    k, a = runs[key]["kestrel"][-1], runs[key]["acados"][-1]
                    log(f"repeat {rep + 1}/{args.repeats} {ocp} {sc} {mode}: kestrel p50 "
                        f"{k['solve_ms']['p50']:.3f} ms, acados p50 {a['solve_ms']['p50']:.3f} ms, RMSE "
                        f"{k['rmse_norm_m'] * 1e3:.3f} / {a['rmse_norm_m'] * 1e3:.3f} mm")
    shutil.rmtree(kes.tmp, ignore_errors=True)

    # 4. output
    rows = {key: aggregate(v["kestrel"], v["acados"], key[2]) for key, v in runs.items()}
    fastest_probe = min(p for v in runs.values() for probes in v["probes_ms"] for p in probes)
    for key, v in runs.items():
        rows[key].update(phase_matched(rows[key]["ratio_p50_pairs"], v["probes_ms"], fastest_probe))
    ir_rows = I.measure(args, spec, cons, ocps, scenarios, modes, tag=args.tag) if args.instructions else None
    info["loadavg_end"] = list(os.getloadavg())
    elapsed = time.time() - t_start
    engine = next(iter(rows.values()))["kestrel_qp_engine"]
    head = (f"kestrel (--qp {args.qp}, engine {engine}) vs acados (comma-deps-acados {info['comma_deps_acados']}, "
            f"best QP variant per OCP and mode). Times in ms per control step (kestrel: wall clock around its solver calls; "
            f"acados: its time_tot), median over {args.repeats} alternating run(s) of each run's p50 / p99, mean of "
            f"the means. Ratio p50: median over the repeats of kestrel's p50 / acados' p50 in the run next to it; "
            f"beside it the ratio of the medians, of each side's fastest run, and the median over the pairs whose "
            f"three speed probes (a fixed Python loop timed before, between and after the pair) saw one speed "
            f"phase, with the number of such pairs and of those in the slow phase. "
            f"RTI: acados is the faster of one solve() per step and the split run's prepare + feedback "
            f"(marked '(split)'); feedback / prepare = acados rti_phase 2 / 1 of the split run. "
            f"CPU: {info['cpu_model']}, {info['cpus']} CPUs, load {info['loadavg_start'][0]:.2f} -> "
            f"{info['loadavg_end'][0]:.2f}.")
    text = head + "\n\n" + table(rows) + "\n\nacados QP variants (screening):\n\n" + screening_table(screen)
    if ir_rows:
        text += "\n\n" + ir_head(args, info) + "\n\n" + I.table(ir_rows)
    print(text)
    log(f"done in {elapsed:.0f} s")
    if args.json:
        res = {"schema": SCHEMA, "system": info,
               "config": config_json(args, spec, cons, ocps, scenarios, modes),
               "cpu_model": info["cpu_model"], "kestrel_qp_engine": engine,
               "results": [{"ocp": o, "scenario": sc, "mode": m, **r} for (o, sc, m), r in rows.items()],
               "acados_screening": [{"ocp": o, "mode": m, **d} for (o, m), d in screen.items()],
               "acados_build_s": build_s,
               "runs": [{"ocp": o, "scenario": sc, "mode": m, **v} for (o, sc, m), v in runs.items()],
               "table_markdown": table(rows), "elapsed_s": elapsed}
        if ir_rows:
            res["instructions"] = ir_json(ir_rows)
            res["instructions_table_markdown"] = I.table(ir_rows)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n")
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
