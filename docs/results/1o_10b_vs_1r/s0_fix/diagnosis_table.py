#!/usr/bin/env python3
# The diagnosis table of docs/RESULTS.md from two diagnose-s0 JSON files:
#   diagnosis_table.py diagnosis/cf_s1@MARK_msgs_on.json diagnosis/cf_s1@MARK_msgs_off.json
import json,sys,os
on=json.load(open(sys.argv[1])); off=json.load(open(sys.argv[2]))
print("| laydown | win % msgs on [95% CI] | off | t=0 unseen Roach error (cells), slope | first-step shift, s0 row of Roach / Overlord zeroed (cells) | unseen Roach error t=10 / 25 (cells) | unseen at t=25 nearer the Overlord | Roach position MSE t=0 / 10 / 25 (msgs off) | halluc. within / beyond sight per agent step, on (off) |")
print("|---|---|---:|---|---|---|---:|---|---|")
for a,b in zip(on,off):
    st={s['t']:s for s in a['steps']}; sb={s['t']:s for s in b['steps']}
    name=os.path.basename(a['laydown']).replace('.toml','')
    h=a['hallucinations']; hb=b['hallucinations']
    print(f"| {name} | {100*a['win_rate']:.1f} [{100*a['win_rate_lo']:.1f}, {100*a['win_rate_hi']:.1f}] | {100*b['win_rate']:.1f} | {st[0]['hidden_pos_err_cells']:.1f}, {st[0]['hidden_slope']:.2f} | {a['first_step']['unit_row_shift_cells']:.1f} / {a['first_step']['ref_row_shift_cells']:.1f} | {st[10]['hidden_pos_err_cells']:.1f} / {st[25]['hidden_pos_err_cells']:.1f} | {st[25]['hidden_nearer_ref_fraction']:.2f} | {st[0]['state_pos_mse']:.3f} / {st[10]['state_pos_mse']:.3f} / {st[25]['state_pos_mse']:.3f} ({sb[10]['state_pos_mse']:.3f} / {sb[25]['state_pos_mse']:.3f} at 10 / 25) | {h['within_sight_per_agent_step']:.3f} / {h['beyond_sight_per_agent_step']:.3f} ({hb['within_sight_per_agent_step']:.3f} / {hb['beyond_sight_per_agent_step']:.3f}) |")
