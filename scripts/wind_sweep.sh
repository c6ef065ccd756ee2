#!/usr/bin/env bash
# The constant-wind sweep on the line, with and without the disturbance
# estimator: prints a Markdown table of max and final position error per
# wind fraction (m g), and whether the run was lost.
#
#   scripts/wind_sweep.sh [--solver sqp|rti] [--plant rk4|physics] ...
#
# Extra arguments go to every `kestrel track wind` call. Needs a release
# build (`cargo build --release`) and python3.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
kestrel=target/release/kestrel
fractions="${FRACTIONS:-0.05 0.1 0.2 0.3 0.5 0.7 1.0 1.2 1.5 1.7 1.8 1.9}"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "| wind (m g) | max e none (m) | final e none (m) | lost none | max e ekf (m) | final e ekf (m) | lost ekf |"
echo "|---:|---:|---:|---|---:|---:|---|"
for f in $fractions; do
  row="| $f"
  for est in none ekf; do
    "$kestrel" track wind --wind-fraction "$f" --estimator "$est" --no-plots --force \
      --out "$work/run" --json "$work/$est.json" "$@" >/dev/null 2>&1
    row+=$(python3 -c '
import json, sys
d = json.load(open(sys.argv[1]))
lost = "yes" if d["lost"] else "no"
print(" | %.4f | %.4f | %s" % (d["max_error_m"], d["final_error_m"], lost), end="")
' "$work/$est.json")
  done
  echo "$row |"
done
