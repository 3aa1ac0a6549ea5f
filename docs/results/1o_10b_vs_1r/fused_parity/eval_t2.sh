#!/usr/bin/env bash
# Issue 13's headline, step 2: greedy training win rate of launch_t2.sh's snapshots
# (runs/fused_parity/snap/t2_sSEED@MARK), 1,000 episodes on the train laydown (eval seed
# 20000, the fixed set), with the run's wall time at each checkpoint (its state.json); one JSON line
# per snapshot into eval/t2_sSEED.jsonl. From the repository root with a release build:
#   docs/results/1o_10b_vs_1r/fused_parity/eval_t2.sh [SEED] [MARK...]   # default 1, 1000k..1750k
set -eu
SEED=${1:-1}
shift || true
MARKS=${*:-1000k 1250k 1500k 1750k}
HERE=docs/results/1o_10b_vs_1r/fused_parity
BIN=${COP_TRAIN:-target/release/cop-train}
mkdir -p $HERE/eval
for m in $MARKS; do
  snap=runs/fused_parity/snap/t2_s$SEED@$m
  [ -d "$snap" ] || { echo "no $snap" >&2; continue; }
  "$BIN" eval --run "$snap" --laydowns train --episodes 1000 --json > "$HERE/eval/t2_s$SEED@$m.json"
  python3 - "$snap" "$HERE/eval/t2_s$SEED@$m.json" "$m" <<'PY'
import json, sys
snap, ev, mark = sys.argv[1:]
st = json.load(open(f"{snap}/checkpoint/state.json"))
t = st["t_env"]
el = st["elapsed_s"]  # the run's wall time at the checkpoint
e = json.load(open(ev))[0]
print(json.dumps({"snapshot": mark, "t_env": t, "elapsed_s": round(el, 1),
                  "train_win": e["win_rate"], "lo": round(e["win_rate_lo"], 4), "hi": round(e["win_rate_hi"], 4)}))
PY
done | tee -a $HERE/eval/t2_s$SEED.jsonl
