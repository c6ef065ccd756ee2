"""Time per control step against the horizon N, kestrel and acados (run via ./run horizon).

For each N: a copy of the spec with `[ocp] horizon_steps = N` (everything
else unchanged: the step stays, so the horizon gets longer in time), then the
comparison of compare.py on it (nominal OCP): acados' QP variants screened
at that N (partial condensing with cond_N = N and 5, full condensing, each
BALANCE and SPEED; the fastest with the default's RMSE is kept), then
alternating timed runs of both sides. Writes a Markdown table, the JSON and
a PNG (median over runs of the per-run p50 against N, with the range of the
per-run p50s as error bars), drawn by `examples/horizon_plot.rs`.
"""
from __future__ import annotations

import argparse
import contextlib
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


def spec_with_horizon(spec: Path, n: int, where: Path) -> Path:
    text = spec.read_text()
    new, count = re.subn(r"(?m)^(horizon_steps\s*=\s*)\d+", rf"\g<1>{n}", text)
    if count != 1:
        raise SystemExit(f"{spec}: expected one `horizon_steps = ...` line, found {count}")
    where.mkdir(parents=True, exist_ok=True)
    out = where / f"{spec.stem}-N{n}.toml"
    out.write_text(new)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/acados/run horizon", description="time per step against N")
    ap.add_argument("--horizons", default="10,20,50,100", help="N values (default 10,20,50,100)")
    ap.add_argument("--only", default="circle", help="scenarios (default circle)")
    ap.add_argument("--modes", default="rti,sqp")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--screen-rounds", type=int, default=1)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--png", type=Path, help="the plot (default: next to --json, else .work/horizon.png)")
    ap.add_argument("--spec", type=Path, required=True)
    ap.add_argument("--constrained", type=Path, required=True)
    ap.add_argument("--kestrel", type=Path, required=True)
    ap.add_argument("--plotter", type=Path, required=True, help="target/release/examples/horizon_plot")
    ap.add_argument("--work", type=Path, required=True)
    args, rest = ap.parse_known_args(argv)
    horizons = [int(x) for x in args.horizons.split(",") if x.strip()]
    work = args.work.resolve()
    tmp = Path(tempfile.mkdtemp(prefix="kbench-horizon-", dir=work))
    points = []
    system = None
    for n in horizons:
        spec = spec_with_horizon(args.spec.resolve(), n, work / "horizon")
        js = tmp / f"N{n}.json"
        C.log(f"horizon N = {n}: {spec}")
        with contextlib.redirect_stdout(sys.stderr):     # its own tables go to the log
            C.main(["--spec", str(spec), "--constrained", str(args.constrained), "--kestrel", str(args.kestrel),
                    "--work", str(work), "--ocp", "nominal", "--only", args.only, "--modes", args.modes,
                    "--repeats", str(args.repeats), "--screen-rounds", str(args.screen_rounds), "--tag", f"n{n}_",
                    "--json", str(js), *rest])
        d = json.loads(js.read_text())
        system = system or d["system"]
        system.setdefault("loadavg_per_horizon", {})[str(n)] = [d["system"]["loadavg_start"],
                                                                d["system"]["loadavg_end"]]
        for r in d["results"]:
            points.append({"N": n, "scenario": r["scenario"], "mode": r["mode"], "kestrel_ms": r["kestrel_ms"],
                           "acados_ms": r["acados_ms"], "ratio_p50": r["ratio_p50"],
                           "acados_variant": r["acados_variant"],
                           "acados_split": r.get("acados_rti_timing", "").startswith("split"),
                           "kestrel_rmse_norm_m": r["kestrel_rmse_norm_m"],
                           "acados_rmse_norm_m": r["acados_rmse_norm_m"]})
    L = ["| scenario | mode | N | kestrel ms p50 [range of runs] | acados ms p50 [range of runs] | ratio p50 | "
         "acados QP variant (best at this N) |", "|---|---|---:|---|---|---:|---|"]
    for p in sorted(points, key=lambda p: (p["scenario"], p["mode"], p["N"])):
        k, a = p["kestrel_ms"], p["acados_ms"]
        L.append(f"| {p['scenario']} | {p['mode']} | {p['N']} | {k['p50']:.3f} [{k['p50_min']:.3f}-{k['p50_max']:.3f}] | "
                 f"{a['p50']:.3f} [{a['p50_min']:.3f}-{a['p50_max']:.3f}] | {p['ratio_p50']:.2f} | "
                 f"{p['acados_variant']}{' (split)' if p['acados_split'] else ''} |")
    head = (f"Time per control step against the horizon N (nominal OCP, step unchanged), median over {args.repeats} "
            f"alternating run(s) of each run's p50, [min-max of the runs' p50]; acados at its best QP variant for "
            f"each N. CPU: {system['cpu_model']}, {system['cpus']} CPUs, load per N "
            + ", ".join(f"{n}: {v[0][0]:.2f} -> {v[1][0]:.2f}" for n, v in system["loadavg_per_horizon"].items())
            + ".")
    text = head + "\n\n" + "\n".join(L)
    print(text)
    png = args.png or (args.json.with_suffix(".png") if args.json else work / "horizon.png")
    series = []
    for sc in sorted({p["scenario"] for p in points}):
        for mode in [m for m in ("rti", "sqp") if any(p["mode"] == m for p in points)]:
            for who in ("kestrel", "acados"):
                pts = [p for p in points if p["scenario"] == sc and p["mode"] == mode]
                series.append({"label": f"{who} {mode.upper()}{'' if len({p['scenario'] for p in points}) == 1 else ' ' + sc}",
                               "who": who, "mode": mode,
                               "points": [[p["N"], p[f"{who}_ms"]["p50"], p[f"{who}_ms"]["p50_min"],
                                           p[f"{who}_ms"]["p50_max"]] for p in pts]})
    plot = {"title": f"Time per control step against N ({system['cpu_model']})",
            "x_label": "horizon N (shooting intervals)", "y_label": "ms per control step (p50)", "series": series}
    plot_json = tmp / "plot.json"
    plot_json.write_text(json.dumps(plot))
    png.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([str(args.plotter), str(plot_json), str(png)], check=True)
    C.log(f"wrote {png}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"schema": "kestrel-vs-acados-horizon/1", "system": system,
                                         "horizons": horizons, "points": points, "table_markdown": "\n".join(L),
                                         "png": str(png)}, indent=1) + "\n")
        C.log(f"wrote {args.json}")
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
