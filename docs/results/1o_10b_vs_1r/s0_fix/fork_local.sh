#!/usr/bin/env bash
# Issue 18, in-sight hallucinations: forks spread_s1 at its 1.5M checkpoint (replay buffer
# included) into runs/s0_fix/local${W}_s1 with `aux.w_local = W` (default 10; spread_s1 has 1)
# and trains it to the same 1.75M budget, so the fork and spread_s1@1750k differ only in the
# local-consistency weight of their last 250k env steps. Waits for the checkpoint; while the fork
# trains, spread_s2 is paused (killed right after its next checkpoint) so that no more than two
# runs share the two cores. Run from the repository root:
#   nohup docs/results/1o_10b_vs_1r/s0_fix/fork_local.sh [W] >> runs/s0_fix/fork_local.log 2>&1 &
set -eu
W=${1:-10}
SRC=runs/s0_fix/spread_s1
DST=runs/s0_fix/local${W}_s1
BIN=$(realpath target/release/cop-train)
t_of() { python3 -c "import json;print(json.load(open('$1/checkpoint/state.json'))['t_env'])"; }
until [ "$(t_of $SRC)" -ge 1500000 ]; do sleep 15; done
t=$(t_of $SRC)
[ "$t" -lt 1550000 ] || { echo "missed the 1.5M checkpoint (t_env $t)"; exit 1; }
mkdir -p "$DST.tmp"
cp -r "$SRC/checkpoint" "$SRC/config.toml" "$SRC/run.json" "$SRC/metrics.csv" "$SRC/track.csv" "$DST.tmp/"
[ "$(t_of $DST.tmp)" = "$t" ] || { echo "checkpoint changed while copying"; exit 1; }
sed -i "s/^w_local = .*/w_local = $W.0/" "$DST.tmp/config.toml"
grep -q "^w_local = $W.0" "$DST.tmp/config.toml"
mv "$DST.tmp" "$DST"
echo "$(date +%T) forked $SRC at t_env $t into $DST (w_local $W)"
# Pause spread_s2 right after its next checkpoint.
S2=runs/s0_fix/spread_s2/checkpoint/state.json
m0=$(stat -c %Y $S2)
while [ "$(stat -c %Y $S2)" = "$m0" ]; do sleep 5; done
sleep 5
pkill -f 'train --resume runs/s0_fix/spread_s2' && echo "$(date +%T) paused spread_s2 at t_env $(t_of runs/s0_fix/spread_s2)"
nohup "$BIN" train --resume "$DST" --quiet >> "$DST.log" 2>&1 &
echo "$(date +%T) resumed $DST"
