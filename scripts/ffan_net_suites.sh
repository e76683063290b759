#!/bin/sh
# The estimated-flow rows of docs/results.md: FFAN with the shipped 3DFlowNet weights (models/)
# on the four folding test suites and on the validation suites fold-val, fold-val-medium and
# fold-val-hard. One JSON per run under out/ffan/; `python3 scripts/figures/ffan_tables.py` makes
# the tables from them, with scripts/ffan_gt_suites.sh for the ground-truth-flow rows. Run from
# the repository root; `B=path/to/clothcorr` picks another binary. Every policy here uses the
# simulator's particle positions and mesh graph (privileged); look=3 also simulates its candidates.
set -e
if [ -z "$B" ]; then cargo build --release; B=target/release/clothcorr; fi
mkdir -p out/ffan
for s in fold-aligned fold-easy fold-medium fold-hard; do
  # ffan: estimated flow (K = 1), RANSAC alignment, 3DPickNet1/2; then without alignment.
  $B eval --policy ffan --suite $s --no-picture --json out/ffan/eval_${s}_net.json
  $B eval --policy ffan --no-align --suite $s --no-picture --json out/ffan/eval_${s}_net_noalign.json
  # The aligned-goal nets (flownet_aligned, picknet*_aligned) for the pass after alignment; then
  # also a goal RANSAC would move by at most 50 mm left where it is.
  $B eval --policy ffan:pass2=aligned --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned.json
  $B eval --policy ffan:pass2=aligned,snap=50 --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50.json
done
# Validation suite (200 goals): the settings are chosen here, not on the test suites.
$B eval --policy ffan --suite fold-val --no-picture --json out/ffan/eval_fold-val_net.json
$B eval --policy ffan:pass2=aligned --suite fold-val --no-picture --json out/ffan/eval_fold-val_net_pass2aligned.json
$B eval --policy ffan:pass2=aligned,snap=50 --suite fold-val --no-picture --json out/ffan/eval_fold-val_net_pass2aligned_snap50.json
# A second arm at the longest flow a third of the towel away (second-pick=flow), and the pick
# nets' candidates simulated from the true state (look=3, privileged).
for s in fold-aligned fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,second-pick=flow --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_flowsecond.json
  $B eval --policy ffan:pass2=aligned,snap=50,look=3 --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_look3.json
done
# Test-time augmentation: the flow averaged over the mesh's 4 symmetries (sym=mesh), the pick
# nets' scores over the grid's 8 (pick-sym=grid).
for s in fold-aligned fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,sym=mesh,pick-sym=grid --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_tta.json
done
# The thesis' K = 3 flow iterations, and flow-rule picks in place of the pick nets.
for s in fold-aligned fold-hard; do
  $B eval --policy ffan --iters 3 --suite $s --no-picture --json out/ffan/eval_${s}_net_k3.json
  $B eval --policy ffan:picks=rule --suite $s --no-picture --json out/ffan/eval_${s}_net_rule.json
done
# The pick bank (models/pick_bank.npz, `clothcorr train pickbank`): picks and places retrieved
# from the nearest training folds, after the aligned-goal flow net (ffan-best) and after the
# default pipeline.
for s in fold-aligned fold-easy fold-medium fold-hard fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,picks=bank --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_bank.json
done
for s in fold-aligned fold-easy fold-medium fold-hard; do
  $B eval --policy ffan:picks=bank --suite $s --no-picture --json out/ffan/eval_${s}_net_bank.json
done
# The bank's turn search (ffan-turn: every turn of every example; the flow only chooses the labelling).
for s in fold-aligned fold-hard; do
  $B eval --policy ffan:picks=bank,bank-turn=on --suite $s --no-picture --json out/ffan/eval_${s}_net_bank_turn.json
done
# The turned validation suites. fold-val-medium: all 200 cases.
$B eval --policy ffan --suite fold-val-medium --no-picture --json out/ffan/eval_fold-val-medium_net.json
$B eval --policy ffan:pass2=aligned,snap=50 --suite fold-val-medium --no-picture --json out/ffan/eval_fold-val-medium_net_pass2aligned_snap50.json
$B eval --policy ffan:pass2=aligned,snap=50,picks=bank --suite fold-val-medium --no-picture --json out/ffan/eval_fold-val-medium_net_pass2aligned_snap50_bank.json
$B eval --policy ffan:pass2=aligned,snap=50,picks=bank,bank-fit=rigid --suite fold-val-medium --no-picture --json out/ffan/eval_fold-val-medium_net_pass2aligned_snap50_bank_rigid.json
# fold-val-hard: its first 40 cases (the turn search costs about 2.7 s per action).
$B eval --policy ffan --suite fold-val-hard --cases 40 --no-picture --json out/ffan/eval_fold-val-hard_net.json
$B eval --policy ffan:picks=bank,bank-turn=on --suite fold-val-hard --cases 40 --no-picture --json out/ffan/eval_fold-val-hard_net_bank_turn.json
$B eval --policy ffan:pass2=aligned,snap=50,picks=bank,bank-turn=on --suite fold-val-hard --cases 40 --no-picture --json out/ffan/eval_fold-val-hard_net_pass2aligned_snap50_bank_turn.json
