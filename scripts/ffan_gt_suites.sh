#!/bin/sh
# The ground-truth-flow rows of docs/results.md: FFAN with the ground-truth flow (privileged) on
# the four folding test suites, with and without RANSAC alignment, with the pick nets and with
# the flow rule, beside oracle-flow and random; then, on fold-aligned, the simulated lookahead
# (privileged) and the pick bank on the true flow. One JSON per run under out/ffan/;
# `python3 scripts/figures/ffan_tables.py` makes the tables from them. Run from the repository
# root; `B=path/to/clothcorr` picks another binary.
set -e
if [ -z "$B" ]; then cargo build --release; B=target/release/clothcorr; fi
mkdir -p out/ffan
for s in fold-aligned fold-easy fold-medium fold-hard; do
  # ffan-gt: ground-truth flow, RANSAC, 3DPickNet1/2; then without alignment; then flow-rule picks.
  $B eval --policy ffan --flow gt --suite $s --no-picture --json out/ffan/eval_${s}_gt.json
  $B eval --policy ffan --flow gt --no-align --suite $s --no-picture --json out/ffan/eval_${s}_gt_noalign.json
  $B eval --policy ffan:picks=rule --flow gt --suite $s --no-picture --json out/ffan/eval_${s}_gt_rule.json
  $B eval --policy ffan:picks=rule --flow gt --no-align --suite $s --no-picture --json out/ffan/eval_${s}_gt_noalign_rule.json
  $B eval --policy oracle-flow --suite $s --no-picture --json out/ffan/eval_${s}_oracle.json
  $B eval --policy random --suite $s --no-picture --json out/ffan/eval_${s}_random.json
done
# oracle-replay (the goal's own actions): the 0 mm check of the simulator's determinism.
$B eval --policy oracle-replay --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_replay.json
# look=3: the pick nets' candidates simulated from the true state (privileged), on the true flow.
$B eval --policy ffan:flow=gt,look=3 --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_gt_look3.json
# The pick bank (retrieval over the training folds) on the true flow, with and without RANSAC.
$B eval --policy ffan:flow=gt,picks=bank --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_gt_bank.json
$B eval --policy ffan:flow=gt,align=off,picks=bank --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_gt_noalign_bank.json
# The bank's turn search (every turn of every example; the flow only chooses the labelling).
for s in fold-aligned fold-hard; do
  $B eval --policy ffan:flow=gt,picks=bank,bank-turn=on --suite $s --no-picture --json out/ffan/eval_${s}_gt_bank_turn.json
done
