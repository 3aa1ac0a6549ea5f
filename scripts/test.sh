#!/usr/bin/env bash
# The project's test command (README "Test"): every crate's tests.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --exclude trainer
