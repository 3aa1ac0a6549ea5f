#!/usr/bin/env bash
# The project's test command (README "Test"): every crate's tests.
#
#   scripts/test.sh                      # everything: deploy crates, the trainer, then the
#                                        # trainer with the `torch` feature (libtorch)
#   COP_SKIP_TORCH=1 scripts/test.sh     # without the `torch` half (no libtorch install)
#   COP_SKIP_TRAINER=1 scripts/test.sh   # deploy crates only
#
# The trainer's default build needs no libtorch (the fused learner); its `torch` feature (the
# tch learner, the baselines only it implements, the tch-vs-fused checks) does:
# scripts/setup-torch.sh installs it once into a cache directory outside the checkout (~4.7 GB,
# about 80 s here) and later runs reuse it.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== tests: runtime, firmware_sim, codegen, integration tests"
cargo test --workspace --exclude trainer

if [ "${COP_SKIP_TRAINER:-0}" = 1 ]; then
  echo "== tests: trainer skipped (COP_SKIP_TRAINER=1)"
  exit 0
fi
echo "== tests: trainer (no features: the fused learner, no libtorch)"
cargo test -p trainer

if [ "${COP_SKIP_TORCH:-0}" = 1 ]; then
  echo "== tests: trainer --features torch skipped (COP_SKIP_TORCH=1)"
  exit 0
fi
echo "== tests: trainer --features torch (the tch learner; libtorch)"
eval "$(scripts/setup-torch.sh --env)"
cargo test -p trainer --features torch
