#!/usr/bin/env bash
# Whole-loop env steps/s of one training run per learner and thread count, side by side in
# turn on a quiet machine (issue 13): budget_fused.toml (4 updates per rollout batch) from
# scratch for SECS seconds each (default 240), the rate taken between the first metrics row
# after learning started and the last one. Needs a `torch` build (COP_TRAIN, default
# target/release/cop-train) and libtorch on the library path (scripts/setup-torch.sh --env).
#   docs/results/1o_10b_vs_1r/fused_parity/loop_bench.sh [SECS] > loop_bench.jsonl
set -euo pipefail
SECS=${1:-240}
BIN=${COP_TRAIN:-target/release/cop-train}
HERE=$(cd "$(dirname "$0")" && pwd)
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
for spec in fused:2 fused:1 tch:1 tch:2; do
  backend=${spec%:*}
  threads=${spec#*:}
  out="$TMP/$backend-$threads"
  timeout "$SECS" "$BIN" train --map 1o_10b_vs_1r --method cop --config "$HERE/budget_fused.toml" \
    --backend "$backend" --threads "$threads" --steps 2000000 --quiet --out "$out" >/dev/null 2>&1 || true
  python3 - "$out/metrics.csv" "$backend" "$threads" <<'PY'
import csv, json, sys
rows = [r for r in csv.DictReader(open(sys.argv[1])) if int(r["train_steps"]) > 0]
a, b = rows[0], rows[-1]
dt = float(b["elapsed_s"]) - float(a["elapsed_s"])
steps = int(b["t_env"]) - int(a["t_env"])
print(json.dumps({"backend": sys.argv[2], "threads": int(sys.argv[3]), "t_env": [int(a["t_env"]), int(b["t_env"])],
                  "seconds": round(dt, 1), "env_steps_per_s": round(steps / dt, 1),
                  "train_steps": int(b["train_steps"]) - int(a["train_steps"])}))
PY
done
