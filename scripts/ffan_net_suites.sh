#!/bin/sh
# FFAN with the shipped 3DFlowNet (models/flownet.safetensors) on the folding suites: the full
# method (estimated flow, K = 1 as chosen on validation, RANSAC, pick nets), without alignment,
# with the aligned-goal nets after alignment (pass2=aligned: flownet_aligned, picknet*_aligned),
# the same with goals RANSAC would move by at most 50 mm kept where they are (snap=50, session 7),
# and with the thesis' K = 3 iterations; one JSON per run under out/ffan/ (the README's Table 4.1 / 4.2 and Fig. 4.7 rows, with
# scripts/ffan_gt_suites.sh for the ground-truth-flow rows). Run from the repository root;
# `B=path/to/clothcorr` picks another binary.
set -e
if [ -z "$B" ]; then cargo build --release; B=target/release/clothcorr; fi
mkdir -p out/ffan
for s in fold-aligned fold-easy fold-medium fold-hard; do
  $B eval --policy ffan --suite $s --no-picture --json out/ffan/eval_${s}_net.json
  $B eval --policy ffan --no-align --suite $s --no-picture --json out/ffan/eval_${s}_net_noalign.json
  $B eval --policy ffan:pass2=aligned --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned.json
  $B eval --policy ffan:pass2=aligned,snap=50 --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50.json
done
# The validation suite the session-6 variants were chosen on.
$B eval --policy ffan --suite fold-val --no-picture --json out/ffan/eval_fold-val_net.json
$B eval --policy ffan:pass2=aligned --suite fold-val --no-picture --json out/ffan/eval_fold-val_net_pass2aligned.json
$B eval --policy ffan:pass2=aligned,snap=50 --suite fold-val --no-picture --json out/ffan/eval_fold-val_net_pass2aligned_snap50.json
# Session 8: a second arm at the longest flow (second-pick=flow), and the privileged simulator
# lookahead over the pick nets' candidates (look=3), on the aligned suite and fold-val.
for s in fold-aligned fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,second-pick=flow --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_flowsecond.json
  $B eval --policy ffan:pass2=aligned,snap=50,look=3 --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_look3.json
done
# Session 9: both nets averaged over the towel's symmetries (sym=mesh for the flow, pick-sym=grid
# for the pick nets: test-time augmentation).
for s in fold-aligned fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,sym=mesh,pick-sym=grid --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_tta.json
done
for s in fold-aligned fold-hard; do
  $B eval --policy ffan --iters 3 --suite $s --no-picture --json out/ffan/eval_${s}_net_k3.json
  $B eval --policy ffan:picks=rule --suite $s --no-picture --json out/ffan/eval_${s}_net_rule.json
done
# Session 10: picks and places from the pick bank (models/pick_bank.npz, `clothcorr train
# pickbank`), after the aligned-goal flow net and after the default pipeline.
for s in fold-aligned fold-easy fold-medium fold-hard fold-val; do
  $B eval --policy ffan:pass2=aligned,snap=50,picks=bank --suite $s --no-picture --json out/ffan/eval_${s}_net_pass2aligned_snap50_bank.json
done
for s in fold-aligned fold-easy fold-medium fold-hard; do
  $B eval --policy ffan:picks=bank --suite $s --no-picture --json out/ffan/eval_${s}_net_bank.json
done
# Session 10: the pick bank's turn search (every turn of every example; the flow only labels).
for s in fold-aligned fold-hard; do
  $B eval --policy ffan:picks=bank,bank-turn=on --suite $s --no-picture --json out/ffan/eval_${s}_net_bank_turn.json
done
