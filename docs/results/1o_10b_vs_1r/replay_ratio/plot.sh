#!/usr/bin/env bash
# The curve in docs/RESULTS.md ("Training length and replay ratio"): 32-episode greedy tests
# every 10k env steps of each run (the lr fork's rows up to 1M are its parent's).
cd "$(dirname "$0")"
${BIN:-cop-train} plot --curve "default (1 update/batch), seed 1=default_s1" \
  --curve "4 updates/batch, seed 1=upb4_s1" --curve "4 updates/batch, seed 2=upb4_s2" \
  --curve "4 updates/batch, lr 0.0002 after 1M, seed 1=lr_fork/upb4_s1_lr2e-4" \
  --curve "4 updates/batch, lr 5e-4 -> 1e-4 over 2.5M, seed 1=lambda/lrdecay_s1" \
  --curve "same + TD(lambda) 0.6, seed 1=lambda/tdlambda_s1" \
  --column test_win_rate --out win_rate.png
