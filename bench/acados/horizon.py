"""Time per control step against the horizon N, kestrel and acados (run via ./run horizon).

For each N: a copy of the spec with `[ocp] horizon_steps = N` (everything
else unchanged: the step stays, so the horizon gets longer in time), then the
comparison of compare.py on it (nominal OCP): acados' QP variants screened
at that N (partial condensing with cond_N = N and 5, full condensing, each
BALANCE and SPEED; the fastest with the default's RMSE is kept), then
alternating timed runs of both sides. Writes a Markdown table, the JSON and
a PNG (median over runs of the per-run p50 against N, with the range of the
per-run p50s as error bars), drawn by `examples/horizon_plot.rs`.

With `--instructions`, after the timed runs of every N, the instruction
counts of instructions.py at each N (callgrind, the first `--ir-steps`
control steps; acados: all six QP variants flown, the one with the fewest
instructions among those with the default's RMSE kept, the same rule as
`run instructions`), in the table, the JSON and a second PNG (millions of
instructions per step against N). Every N's results are kept in
`.work/horizon/` as they come (`N<N>-time.json`, `N<N>-instructions.json`).
"""
from __future__ import annotations

import argparse
import statistics
import contextlib
import hashlib
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

sys.dont_write_bytecode = True
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import compare as C  # noqa: E402
import instructions as I  # noqa: E402


def spec_with_horizon(spec: Path, n: int, where: Path) -> Path:
    text = spec.read_text()
    new, count = re.subn(r"(?m)^(horizon_steps\s*=\s*)\d+", rf"\g<1>{n}", text)
    if count != 1:
        raise SystemExit(f"{spec}: expected one `horizon_steps = ...` line, found {count}")
    where.mkdir(parents=True, exist_ok=True)
    out = where / f"{spec.stem}-N{n}.toml"
    out.write_text(new)
    return out


def run_ratios(d: dict, r: dict) -> list[float]:
    """kestrel / acados p50 of each repeat (the pair flown back to back), acados
    timed as in the row (one call, or split prepare + feedback)."""
    runs = next(x for x in d["runs"] if (x["ocp"], x["scenario"], x["mode"]) == (r["ocp"], r["scenario"], r["mode"]))
    field = "split_solve_ms" if r.get("acados_rti_timing", "").startswith("split") else "solve_ms"
    return [k["solve_ms"]["p50"] / a[field]["p50"] for k, a in zip(runs["kestrel"], runs["acados"])]


def reusable(js: Path, spec: Path, tag: str, args, kind: str) -> dict | None:
    """The results of an earlier run at this N (`js`: `kind` "time" as this
    script writes it, "instructions" also as `run instructions --spec <N spec>
    --tag n<N>_ --json js` writes it) if they measured the same thing: the
    same spec file, scenarios and modes, repeats and screening rounds (time)
    or control steps (instructions), and neither the kestrel binary nor the
    acados solvers of this N rebuilt since. For `--resume` after an
    interruption, and for counting instructions in a separate process."""
    if not js.exists():
        return None
    d = json.loads(js.read_text())
    c = d.get("config", {})
    same = (c.get("spec_sha256") == hashlib.sha256(spec.read_bytes()).hexdigest() and c.get("ocps") == ["nominal"]
            and c.get("scenarios") == [x for x in C.S.NOMINAL_SCENARIOS if x in args.only.split(",")]
            and c.get("modes") == [m for m in ("rti", "sqp") if m in args.modes.split(",")])
    if kind == "time":
        same = same and d.get("results") and c.get("repeats") == args.repeats \
            and c.get("screen_rounds") == args.screen_rounds and args.kestrel.stat().st_mtime < js.stat().st_mtime
    else:
        same = same and d.get("instructions") and c.get("ir_steps") == args.ir_steps \
            and args.example.stat().st_mtime < js.stat().st_mtime
    # the acados solvers at this N not rebuilt since (their generated code unchanged)
    stamps = [p for m in c.get("modes", []) for p in (args.work.resolve() / "build").glob(f"kbench_{tag}{m}_*/.built")]
    same = same and len(stamps) == 6 * len(c["modes"]) and all(p.stat().st_mtime < js.stat().st_mtime
                                                               for p in stamps)
    if same:
        C.log(f"horizon: {kind} at this N taken from {js} (measured the same way, binaries not rebuilt since)")
    return d if same else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/acados/run horizon", description="time per step against N")
    ap.add_argument("--horizons", default="10,20,50,100", help="N values (default 10,20,50,100)")
    ap.add_argument("--only", default="circle", help="scenarios (default circle)")
    ap.add_argument("--modes", default="rti,sqp")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--screen-rounds", type=int, default=1)
    ap.add_argument("--instructions", action="store_true",
                    help="also count instructions per control step at every N (callgrind, both sides)")
    I.add_arguments(ap)
    ap.add_argument("--ir-horizons", help="the N at which to count instructions (default: every N of --horizons; "
                    "callgrind is slow at large N)")
    ap.add_argument("--resume", action="store_true",
                    help="take an N's results from .work/horizon/N<N>-{time,instructions}.json when they were "
                         "measured the same way (same spec, options and binaries) instead of measuring again")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--png", type=Path, help="the time plot (default: next to --json, else .work/horizon.png); "
                    "the instruction plot goes next to it, <name>-instructions.png")
    ap.add_argument("--spec", type=Path, required=True)
    ap.add_argument("--constrained", type=Path, required=True)
    ap.add_argument("--kestrel", type=Path, required=True)
    ap.add_argument("--plotter", type=Path, required=True, help="target/release/examples/horizon_plot")
    ap.add_argument("--work", type=Path, required=True)
    args, rest = ap.parse_known_args(argv)
    horizons = [int(x) for x in args.horizons.split(",") if x.strip()]
    if args.instructions and (args.example is None or not args.example.exists()):
        raise SystemExit(f"--instructions: no kestrel example binary at {args.example} (run passes it)")
    work = args.work.resolve()
    keep = work / "horizon"
    tmp = Path(tempfile.mkdtemp(prefix="kbench-horizon-", dir=work))
    common = ["--constrained", str(args.constrained), "--kestrel", str(args.kestrel), "--work", str(work),
              "--ocp", "nominal", "--only", args.only, "--modes", args.modes]
    specs = {n: spec_with_horizon(args.spec.resolve(), n, keep) for n in horizons}
    points = []
    system = None
    for n in horizons:
        js = keep / f"N{n}-time.json"
        C.log(f"horizon N = {n}: {specs[n]}")
        d = reusable(js, specs[n], f"n{n}_", args, "time") if args.resume else None
        if d is None:
            with contextlib.redirect_stdout(sys.stderr):     # its own tables go to the log
                C.main(["--spec", str(specs[n]), *common, "--repeats", str(args.repeats),
                        "--screen-rounds", str(args.screen_rounds), "--tag", f"n{n}_", "--json", str(js), *rest])
            d = json.loads(js.read_text())
        system = system or d["system"]
        system.setdefault("loadavg_per_horizon", {})[str(n)] = [d["system"]["loadavg_start"],
                                                                d["system"]["loadavg_end"]]
        for r in d["results"]:
            points.append({"N": n, "scenario": r["scenario"], "mode": r["mode"], "kestrel_ms": r["kestrel_ms"],
                           "acados_ms": r["acados_ms"],
                           # computed here, not read: results written before the
                           # harness took the pair median meant the ratio of the medians
                           "ratio_p50": float(statistics.median(run_ratios(d, r))),
                           "ratio_p50_runs": run_ratios(d, r),
                           "acados_variant": r["acados_variant"],
                           "acados_split": r.get("acados_rti_timing", "").startswith("split"),
                           "kestrel_rmse_norm_m": r["kestrel_rmse_norm_m"],
                           "acados_rmse_norm_m": r["acados_rmse_norm_m"]})
    if args.instructions:
        # after all the clocks: callgrind is slow at large N, and the timed runs should not wait for it
        for n in [int(x) for x in (args.ir_horizons or args.horizons).split(",") if x.strip()]:
            if n not in specs:
                raise SystemExit(f"--ir-horizons: {n} is not in --horizons")
            js = keep / f"N{n}-instructions.json"
            C.log(f"horizon N = {n}: instructions per control step")
            d = reusable(js, specs[n], f"n{n}_", args, "instructions") if args.resume else None
            if d is None:
                with contextlib.redirect_stdout(sys.stderr):
                    C.main(["--spec", str(specs[n]), *common, "--instructions-only", "--ir-steps",
                            str(args.ir_steps), "--example", str(args.example), "--tag", f"n{n}_",
                            "--json", str(js), *rest])
                d = json.loads(js.read_text())
            system.setdefault("instructions_source", {})[str(n)] = str(js)
            system.setdefault("loadavg_per_horizon_instructions", {})[str(n)] = [d["system"]["loadavg_start"],
                                                                                 d["system"]["loadavg_end"]]
            for r in d["instructions"]:
                p = next(p for p in points if (p["N"], p["scenario"], p["mode"]) == (n, r["scenario"], r["mode"]))
                k, b, df = r["kestrel"], r["acados_best"], r["acados_default"]
                p["instructions"] = {
                    "ir_steps": args.ir_steps, "kestrel_ir_per_step": k["ir_per_step"],
                    "kestrel_prepare_ir_per_step": k.get("prepare_ir_per_step"),
                    "kestrel_feedback_ir_per_step": k.get("feedback_ir_per_step"),
                    "acados_ir_per_step": b["ir_per_step"], "acados_variant": b["variant"],
                    "acados_default_ir_per_step": df["ir_per_step"], "ratio": r["ratio"],
                    "ratio_default": r["ratio_default"], "kestrel_rmse_norm_m": k["rmse_norm_m"],
                    "acados_rmse_norm_m": b["rmse_norm_m"],
                    "acados_variants": [{"variant": v["variant"], "ir_per_step": v["ir_per_step"],
                                         "rmse_norm_m": v["rmse_norm_m"], "diverged": v["diverged"]}
                                        for v in r["acados_variants"]]}
    with_ir = any("instructions" in p for p in points)
    L = ["| scenario | mode | N | kestrel ms p50 [range of runs] | acados ms p50 [range of runs] | ratio p50 "
         "[range of runs] | acados QP variant (fastest at this N) |"
         + (" kestrel M instr/step | acados M instr/step | instr ratio | acados QP variant (fewest instr) |"
            if with_ir else ""),
         "|---|---|---:|---|---|---|---|" + ("---:|---:|---:|---|" if with_ir else "")]
    for p in sorted(points, key=lambda p: (p["scenario"], p["mode"], p["N"])):
        k, a = p["kestrel_ms"], p["acados_ms"]
        line = (f"| {p['scenario']} | {p['mode']} | {p['N']} | {k['p50']:.3f} [{k['p50_min']:.3f}-{k['p50_max']:.3f}] | "
                f"{a['p50']:.3f} [{a['p50_min']:.3f}-{a['p50_max']:.3f}] | {p['ratio_p50']:.2f} "
                f"[{min(p['ratio_p50_runs']):.2f}-{max(p['ratio_p50_runs']):.2f}] | "
                f"{p['acados_variant']}{' (split)' if p['acados_split'] else ''} |")
        if with_ir:
            ir = p.get("instructions")
            line += (f" {ir['kestrel_ir_per_step'] / 1e6:.3f} | {ir['acados_ir_per_step'] / 1e6:.3f} | "
                     f"{ir['ratio']:.2f} | {ir['acados_variant']} |" if ir else " - | - | - | - |")
        L.append(line)
    head = (f"Time per control step against the horizon N (nominal OCP, step unchanged), median over {args.repeats} "
            f"alternating run(s) of each run's p50, [min-max of the runs' p50]; ratio = median of the per-pair ratios "
            f"kestrel / acados (each kestrel run with the acados run next to it), [min-max of them]; acados at its fastest QP variant for each N. CPU: {system['cpu_model']}, "
            f"{system['cpus']} CPUs, flags " + ", ".join(f"{f} {'yes' if v else 'no'}"
                                                         for f, v in system["cpu_flags"].items())
            + ", load per N " + ", ".join(f"{n}: {v[0][0]:.2f} -> {v[1][0]:.2f}"
                                          for n, v in system["loadavg_per_horizon"].items()) + ".")
    if with_ir:
        head += (f" Instructions: callgrind Ir per control step inside the solver calls, mean over the first "
                 f"{args.ir_steps} steps; acados at the QP variant with the fewest instructions (default's RMSE).")
    text = head + "\n\n" + "\n".join(L)
    print(text)
    png = args.png or (args.json.with_suffix(".png") if args.json else work / "horizon.png")
    png_ir = png.with_name(png.stem + "-instructions.png") if with_ir else None
    scenarios = sorted({p["scenario"] for p in points})
    modes = [m for m in ("rti", "sqp") if any(p["mode"] == m for p in points)]

    def series(value):
        out = []
        for sc in scenarios:
            for mode in modes:
                pts = [p for p in points if p["scenario"] == sc and p["mode"] == mode]
                for who in ("kestrel", "acados"):
                    vals = [value(p, who) for p in pts]
                    out.append({"label": f"{who} {mode.upper()}{'' if len(scenarios) == 1 else ' ' + sc}",
                                "who": who, "mode": mode,
                                "points": [[p["N"], *v] for p, v in zip(pts, vals) if v is not None]})
        return out

    def plot(spec: dict, out: Path):
        f = tmp / "plot.json"
        f.write_text(json.dumps(spec))
        out.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([str(args.plotter), str(f), str(out)], check=True)
        C.log(f"wrote {out}")

    ms = lambda p, who: [p[f"{who}_ms"]["p50"], p[f"{who}_ms"]["p50_min"], p[f"{who}_ms"]["p50_max"]]  # noqa: E731
    plot({"title": f"Time per control step against N ({system['cpu_model']})",
          "x_label": "horizon N (shooting intervals)", "y_label": "ms per control step (p50, range of runs)",
          "series": series(ms)}, png)
    if with_ir:
        def ir(p, who):
            v = p.get("instructions", {}).get(f"{who}_ir_per_step")
            return None if v is None else [v / 1e6] * 3
        plot({"title": f"Instructions per control step against N (callgrind, first {args.ir_steps} steps)",
              "x_label": "horizon N (shooting intervals)", "y_label": "million instructions per control step",
              "series": series(ir)}, png_ir)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"schema": "kestrel-vs-acados-horizon/2", "system": system,
                                         "horizons": horizons, "repeats": args.repeats,
                                         "screen_rounds": args.screen_rounds,
                                         "ir_steps": args.ir_steps if with_ir else None,
                                         "ir_horizons": sorted(int(n) for n in system.get("instructions_source", {})),
                                         "points": points,
                                         "table_markdown": "\n".join(L), "png": str(png),
                                         "png_instructions": str(png_ir) if png_ir else None}, indent=1) + "\n")
        C.log(f"wrote {args.json}")
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
