#!/bin/sh
# FFAN with ground-truth flow on the folding suites, with and without RANSAC alignment, beside
# oracle-flow and random; one JSON per run under out/ffan/. Run from the repository root;
# `B=path/to/clothcorr` picks another binary.
set -e
if [ -z "$B" ]; then cargo build --release; B=target/release/clothcorr; fi
mkdir -p out/ffan
for s in fold-aligned fold-easy fold-medium fold-hard; do
  $B eval --policy ffan --flow gt --suite $s --no-picture --json out/ffan/eval_${s}_gt.json
  $B eval --policy ffan --flow gt --no-align --suite $s --no-picture --json out/ffan/eval_${s}_gt_noalign.json
  $B eval --policy ffan:picks=rule --flow gt --suite $s --no-picture --json out/ffan/eval_${s}_gt_rule.json
  $B eval --policy ffan:picks=rule --flow gt --no-align --suite $s --no-picture --json out/ffan/eval_${s}_gt_noalign_rule.json
  $B eval --policy oracle-flow --suite $s --no-picture --json out/ffan/eval_${s}_oracle.json
  $B eval --policy random --suite $s --no-picture --json out/ffan/eval_${s}_random.json
done
# Session 8: the privileged simulator lookahead over the pick nets' candidates, on the true flow.
$B eval --policy ffan:flow=gt,look=3 --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_gt_look3.json
# Session 10: the pick bank on the true flow (the query and the goal cloud exact).
$B eval --policy ffan:flow=gt,picks=bank --suite fold-aligned --no-picture --json out/ffan/eval_fold-aligned_gt_bank.json
for s in fold-aligned fold-hard; do
  $B eval --policy ffan:flow=gt,picks=bank,bank-turn=on --suite $s --no-picture --json out/ffan/eval_${s}_gt_bank_turn.json
done
