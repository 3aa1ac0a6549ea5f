#!/usr/bin/env bash
# The project's test command (README "Test"): every crate's tests.
#
#   scripts/test.sh                 # everything: deploy crates, then the trainer
#   COP_SKIP_TRAINER=1 scripts/test.sh   # deploy crates only (no libtorch install)
#
# The trainer needs libtorch: scripts/setup-torch.sh installs it once into a cache directory
# outside the checkout (~4.7 GB, about 80 s here) and later runs reuse it.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== tests: runtime, firmware_sim, codegen, integration tests"
cargo test --workspace --exclude trainer

if [ "${COP_SKIP_TRAINER:-0}" = 1 ]; then
  echo "== tests: trainer skipped (COP_SKIP_TRAINER=1)"
  exit 0
fi
echo "== tests: trainer"
eval "$(scripts/setup-torch.sh --env)"
cargo test -p trainer
