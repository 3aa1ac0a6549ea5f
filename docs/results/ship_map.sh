#!/usr/bin/env bash
# Issue 14: makes a weights-only snapshot runs/MAP/snap/RUN@MARK (docs/results/1o_10b_vs_1r/snapshot.sh)
# the shipped model of MAP. Copies it (config with laydown paths made relative to models/MAP/,
# run.json, metrics, the run's track.csv and log) into models/MAP/, exports models/MAP.cop
# (GPTQ, parity on 100 episodes, --attribute, float-vs-int8 on 1,000), evaluates the float
# policy on train/test1-3 (EVAL_EPISODES each, default 2,000) and runs the int8 file in the
# swarm (range 16, ideal radio, eval seed 20000; SWARM_EPISODES per laydown and condition,
# default 20,000, the paper's count) with messages, without and under 30% loss.
# Run from the repository root with a release build (cop-train, cop-sim):
#   docs/results/ship_map.sh MAP RUN MARK          # e.g. 1o_2r_vs_4r cop_s1 2000k
set -eu
MAP=$1 RUN=$2 MARK=$3
EVAL_EPISODES=${EVAL_EPISODES:-2000}
SWARM_EPISODES=${SWARM_EPISODES:-20000}
THREADS=${THREADS:-2}
SNAP=runs/$MAP/snap/$RUN@$MARK
M=models/$MAP
BIN=target/release
[ -d "$SNAP" ] || { echo "no snapshot $SNAP"; exit 1; }
rm -rf "$M" && mkdir -p "$M/checkpoint" "$M/swarm"
cp "$SNAP/checkpoint/params.safetensors" "$SNAP/checkpoint/state.json" "$M/checkpoint/"
cp "$SNAP/run.json" "$SNAP/metrics.csv" "$M/"
cp runs/$MAP/$RUN/track.csv "$M/"
cp runs/$MAP/$RUN.log "$M/train.log"
sed -e 's#"firmware_sim/laydowns/#"../../firmware_sim/laydowns/#g' -e 's#"docs/#"../../docs/#g' \
  "$SNAP/config.toml" > "$M/config.toml"
$BIN/cop-train export --run $M --out models/$MAP.cop --parity-episodes 100 --attribute \
  --compare-episodes 1000 > $M/export.log 2>&1
LAYS="train test1 test2 test3"
$BIN/cop-train eval --run $M --episodes $EVAL_EPISODES --json --laydowns train,test1,test2,test3 > $M/eval_float.json
files=()
for lay in $LAYS; do
  for v in on off loss30; do
    case $v in on) x="" ;; off) x="--no-messages" ;; loss30) x="--loss 0.3" ;; esac
    $BIN/cop-sim run --model models/$MAP.cop --map $MAP --laydown "$lay" --episodes $SWARM_EPISODES \
      --radio ideal --range 16 --seed 20000 --threads $THREADS $x --json > "$M/swarm/$lay-$v.json"
    files+=("$M/swarm/$lay-$v.json")
  done
done
scripts/swarm_table.py --float $M/eval_float.json "${files[@]}" > $M/swarm.md
echo "shipped $MAP $RUN@$MARK $(date +%T)"
