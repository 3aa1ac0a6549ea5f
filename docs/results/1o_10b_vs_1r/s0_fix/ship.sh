#!/usr/bin/env bash
# Issue 18 / 14: makes an s0_fix snapshot the shipped 1o_10b_vs_1r model. Copies the weights-only
# snapshot runs/s0_fix/snap/RUN@MARK (config with its laydown paths made relative to the run
# directory, run.json, metrics, the run's track.csv and log) into models/1o_10b_vs_1r/, exports
# models/1o_10b_vs_1r.cop with the shipped export's options, evaluates the float policy and runs
# the int8 file in the swarm (2,000 episodes per laydown and condition, eval seed 20000; then
# 20,000 on the paper's four laydowns with messages, without and under 30% loss, into swarm20k/).
# The directory's README.md (written by hand) is kept; update its figures afterwards.
# Run from the repository root with a release build (feature torch for a tch run):
#   docs/results/1o_10b_vs_1r/s0_fix/ship.sh RUN MARK        # e.g. spread_s1 1750k
set -eu
RUN=$1
MARK=$2
SNAP=runs/s0_fix/snap/$RUN@$MARK
M=models/1o_10b_vs_1r
L=firmware_sim/laydowns/1o_10b_vs_1r
BIN=target/release
[ -d "$SNAP" ] || { echo "no snapshot $SNAP"; exit 1; }
KEEP=$(mktemp)
[ -f "$M/README.md" ] && cp "$M/README.md" "$KEEP"
rm -rf "$M" && mkdir -p "$M/checkpoint" "$M/swarm" "$M/swarm20k"
[ -s "$KEEP" ] && cp "$KEEP" "$M/README.md"
rm -f "$KEEP"
cp "$SNAP/checkpoint/params.safetensors" "$SNAP/checkpoint/state.json" "$M/checkpoint/"
cp "$SNAP/run.json" "$SNAP/metrics.csv" "$M/"
cp runs/s0_fix/$RUN/track.csv "$M/"
cp runs/s0_fix/$RUN.log "$M/train.log"
# Laydown files named from the repository root become paths relative to models/1o_10b_vs_1r/.
sed -e 's#"firmware_sim/laydowns/#"../../firmware_sim/laydowns/#g' "$SNAP/config.toml" > "$M/config.toml"
$BIN/cop-train export --run $M --out models/1o_10b_vs_1r.cop --parity-episodes 100 --attribute \
  --compare-episodes 1000 > $M/export.log 2>&1
LAYS="train test1 test2 test3 $L/ood_pair_edges.toml $L/ood_roach_center.toml $L/ood_overlord_adjacent.toml $L/ood_overlord_opposite.toml"
$BIN/cop-train eval --run $M --episodes 2000 --json --laydowns "$(echo $LAYS | tr ' ' ,)" > $M/eval_float.json
scripts/eval_md.py $M/eval_float.json > $M/eval.md
for lay in $LAYS; do
  name=$(basename "$lay" .toml)
  for v in on off loss10 loss30; do
    case $v in on) x="" ;; off) x="--no-messages" ;; loss10) x="--loss 0.1" ;; loss30) x="--loss 0.3" ;; esac
    $BIN/cop-sim run --model models/1o_10b_vs_1r.cop --map 1o_10b_vs_1r --laydown "$lay" --episodes 2000 \
      --radio ideal --range 16 --seed 20000 --threads 2 $x --json > "$M/swarm/$name-$v.json"
  done
done
files=()
for lay in $LAYS; do for v in on off loss10 loss30; do files+=("$M/swarm/$(basename "$lay" .toml)-$v.json"); done; done
scripts/swarm_table.py --float $M/eval_float.json "${files[@]}" > $M/swarm.md
files=()
for name in train test1 test2 test3; do
  for v in on off loss30; do
    case $v in on) x="" ;; off) x="--no-messages" ;; loss30) x="--loss 0.3" ;; esac
    $BIN/cop-sim run --model models/1o_10b_vs_1r.cop --map 1o_10b_vs_1r --laydown $name --episodes 20000 \
      --radio ideal --range 16 --seed 20000 --threads 2 $x --json > "$M/swarm20k/$name-$v.json"
    files+=("$M/swarm20k/$name-$v.json")
  done
done
scripts/swarm_table.py "${files[@]}" > $M/swarm20k.md
echo "shipped $RUN@$MARK $(date +%T)"
