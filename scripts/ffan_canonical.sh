#!/bin/sh
# The fold-canonical tables of docs/results.md: every folding preset on fold-canonical and on
# fold-aligned, and each case's nearest training goal in the pick bank's training set (the
# bank is retrieval, so its results are read beside that distance). One JSON per run under
# out/ffan/; `python3 scripts/figures/ffan_tables.py --section canonical` makes the tables.
# Run from the repository root; `B=path/to/clothcorr` picks another binary, `D=DIR` another
# training set (default data/ffan-fold-aligned-8192: `clothcorr gen --kind fold --count 8192
# --seed 7 --rotate-fraction 0 --out data/ffan-fold-aligned-8192`, models/MANIFEST.md).
set -e
if [ -z "$B" ]; then cargo build --release -p clothcorr; B=target/release/clothcorr; fi
D="${D:-data/ffan-fold-aligned-8192}"
mkdir -p out/ffan
for s in fold-aligned fold-canonical; do
  # PRESET:KEY, the key naming the JSON as the other scripts name it.
  for pk in ffan:net ffan-best:net_pass2aligned_snap50_bank ffan-turn:net_bank_turn ffan-thesis:net_k3 \
    ffan-gt:gt oracle-flow:oracle oracle-replay:replay random:random; do
    $B eval --policy "${pk%%:*}" --suite $s --no-picture --json "out/ffan/eval_${s}_${pk#*:}.json"
  done
  # FFAN on the camera's cloud (CorrNet), with the goal's complete cloud and with its view.
  $B eval --policy ffan-corrnet --suite $s --no-picture --json "out/ffan/eval_${s}_corrnet.json"
  $B eval --policy ffan-corrnet --set goal=visible --suite $s --no-picture --json "out/ffan/eval_${s}_corrnet_visible.json"
  $B suite nearest --suite $s --data "$D" --json "out/ffan/nearest_${s}.json"
done
