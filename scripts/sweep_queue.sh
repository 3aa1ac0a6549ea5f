#!/usr/bin/env bash
# Runs chosen runs of a sweep one after another from a shared queue, so that one or more
# workers (one per free core) can work through a subset of a sweep's runs, e.g. one seed of a
# 3-seed grid, where `cop-train sweep --jobs N` would take every run:
#   echo "0 1 2 3 4 5" > runs/sweeps/sight.queue
#   nohup scripts/sweep_queue.sh sweeps/sight_range.toml runs/sweeps/sight.queue &   # per worker
# Each worker pops the first index under flock and calls `cop-train sweep FILE --run-index I`
# (train or resume, evaluate, export), logging to QUEUE.I.log; it stops when the queue is empty.
# A run interrupted mid-way resumes from its checkpoint when its index is queued again.
set -u
FILE=$1
QUEUE=$2
BIN=${COP_TRAIN:-target/release/cop-train}
while true; do
  i=$(flock "$QUEUE.lock" sh -c 'set -- $(cat "$0"); [ $# -gt 0 ] || exit 1; echo "$1"; shift; echo "$@" > "$0"' "$QUEUE") || break
  echo "$(date +%T) start run $i"
  rc=0
  "$BIN" sweep "$FILE" --run-index "$i" --quiet > "$QUEUE.$i.log" 2>&1 || rc=$?
  echo "$(date +%T) run $i exited with $rc"
done
echo "$(date +%T) queue $QUEUE empty"
