#!/usr/bin/env bash
# Issue 18: evaluates every weights-only snapshot of the given s0_fix runs as it appears
# (runs/s0_fix/snap/RUN@MARK from ../snapshot.sh, marks from 250k), float, 1,000 greedy episodes
# per laydown (eval seed 20000) on the paper's and the ood_* laydowns, and its diagnose-s0.
#   docs/results/1o_10b_vs_1r/s0_fix/eval_snaps.sh drop_s1 h20_s1     # loops until killed
set -u
HERE=docs/results/1o_10b_vs_1r/s0_fix
L=firmware_sim/laydowns/1o_10b_vs_1r
LAYS="train,test1,test2,test3,$L/ood_pair_edges.toml,$L/ood_roach_center.toml,$L/ood_overlord_adjacent.toml,$L/ood_overlord_opposite.toml"
mkdir -p $HERE/eval
while true; do
  for r in "$@"; do
    for snap in runs/s0_fix/snap/$r@*k; do
      [ -d "$snap" ] || continue
      tag=$(basename "$snap")
      mark=${tag#*@}
      [ "$mark" = 0k ] && continue
      out=$HERE/eval/$tag.json
      [ -s "$out" ] && continue
      target/release/cop-train eval --run "$snap" --episodes 1000 --json --laydowns "$LAYS" > "$out.tmp" \
        && mv "$out.tmp" "$out" && echo "$(date +%T) $out"
      $HERE/diagnose.sh "$mark" "$r"
    done
  done
  sleep 60
done
