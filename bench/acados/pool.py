"""Pools the runs of several `bench/acados/run --json` files of the same
commit and machine into one wall-clock table: per row, the median and range of the per-run
ratios (each kestrel run's p50 over that of the acados run flown next to
it, which mostly shares the VM's speed phase), the ratio of the medians of
each side's per-run p50s (acados RTI: the timing the harness chose, one
call or split), the ratio of each side's fastest run (the least
disturbed one), the median ratio of the pairs that ran in one speed phase
(by the speed probes the harness times around each pair, against each
file's fastest probe), the p99 ratio of the medians and the feedback ratio.

    python3 bench/acados/pool.py out/wall-probe.json [more files of the same commit]
"""
import json
import statistics as st
import sys

PHASE_SLOW = 1.5   # as in compare.py


def matched(ratios, phases):
    """The median ratio of the pairs whose speed probes (bench/acados/compare.py)
    all saw one phase, with the number of such pairs and of those in the slow
    phase. `phases[i]` is the set of phases pair i's probes saw, None for a
    pair without probes (a file from before the probes); those are left out,
    and a row without any probed pair shows "-"."""
    probed = [(r, ph) for r, ph in zip(ratios, phases) if ph is not None]
    kept = [r for r, ph in probed if len(ph) == 1]
    slow = sum(ph == {True} for _, ph in probed)
    return f"{st.median(kept):.2f} ({len(kept)}, {slow})" if kept else "-"


def main(files):
    rows = {}
    commits = set()
    for path in files:
        with open(path) as f:
            d = json.load(f)
        commits.add(d["system"]["kestrel_commit"])
        results = {(r["ocp"], r["scenario"], r["mode"]): r for r in d["results"]}
        # each file's phases against its own fastest probe, as compare.py does
        probes = [p for run in d["runs"] for pr in run.get("probes_ms") or [] for p in pr]
        fastest = min(probes) if probes else None
        for run in d["runs"]:
            key = (run["ocp"], run["scenario"], run["mode"])
            r = results[key]
            split = str(r.get("acados_rti_timing") or "").startswith("split")
            e = rows.setdefault(key, {"k50": [], "a50": [], "k99": [], "a99": [], "kfb": [], "afb": [],
                                      "variant": r["acados_variant"],
                                      "rmse": (r["kestrel_rmse_norm_m"], r["acados_rmse_norm_m"])})
            pair_probes = run.get("probes_ms") or [None] * len(run["kestrel"])
            e.setdefault("phases", []).extend(
                None if pr is None or fastest is None else {p > PHASE_SLOW * fastest for p in pr}
                for pr in pair_probes)
            for k, a in zip(run["kestrel"], run["acados"]):
                a_ms = a["split_solve_ms"] if split and a.get("split_solve_ms") else a["solve_ms"]
                e["k50"].append(k["solve_ms"]["p50"])
                e["a50"].append(a_ms["p50"])
                e["k99"].append(k["solve_ms"]["p99"])
                e["a99"].append(a_ms["p99"])
                if key[2] == "rti":
                    e["kfb"].append(k["feedback_ms"]["p50"])
                    if a.get("feedback_ms"):
                        e["afb"].append(a["feedback_ms"]["p50"])
    if len(commits) > 1:
        sys.exit(f"pool: the files come from different commits {sorted(commits)}")
    print("| OCP | scenario | mode | ratio p50, median of the pairs [range] | ratio of the p50 medians | ratio of the fastest runs' p50 | ratio p50, pairs in one speed phase (pairs, slow) "
          "| p50 ms kestrel [runs] / acados [runs] | ratio p99 | ratio feedback p50 "
          "| RMSE mm kestrel / acados | acados QP variant (fastest) |")
    print("|---|---|---|---|---:|---:|---|---|---:|---:|---|---|")
    for key, e in rows.items():
        k50, a50 = st.median(e["k50"]), st.median(e["a50"])
        ratios = [k / a for k, a in zip(e["k50"], e["a50"])]
        p99 = st.median(e["k99"]) / st.median(e["a99"])
        fb = f"{st.median(e['kfb']) / st.median(e['afb']):.2f}" if e["afb"] else "-"
        print(f"| {key[0]} | {key[1]} | {key[2].upper()} "
              f"| {st.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}] | {k50 / a50:.2f} "
              f"| {min(e['k50']) / min(e['a50']):.2f} | {matched(ratios, e['phases'])} "
              f"| {k50:.3f} [{min(e['k50']):.3f}-{max(e['k50']):.3f}] / "
              f"{a50:.3f} [{min(e['a50']):.3f}-{max(e['a50']):.3f}] | {p99:.2f} | {fb} "
              f"| {e['rmse'][0] * 1e3:.3f} / {e['rmse'][1] * 1e3:.3f} | {e['variant']} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
