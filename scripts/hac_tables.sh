#!/bin/sh
# HAC-Cloth's chapter-5 tables: `clothcorr eval` of the shipped hac-* presets (weights in
# models/, or W=DIR for another folder) on each suite and horizon, one JSON per row in out/hac/,
# then the markdown tables (scripts/figures/hac_tables.py). Presets without weights are skipped.
# BIN=the clothcorr binary (default target/release/clothcorr).
set -e
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/clothcorr}
OUT=out/hac
mkdir -p $OUT
SET=""
[ -n "$W" ] && SET="--set weights=$W"
has() { [ -f "${W:-models}/hac_$1_$2_actor.safetensors" ]; }
for input in gt estimated goal_points; do
  preset=hac-fold-$(echo $input | tr _ -)
  if has fold $input; then
    $BIN eval --policy $preset $SET --suite fold-aligned --horizon 5 --json $OUT/fold-aligned_${input}_h5.json --no-picture
    $BIN eval --policy $preset $SET --suite fold-aligned --horizon 1 --json $OUT/fold-aligned_${input}_h1.json --no-picture
    $BIN eval --policy $preset $SET --suite fold-canonical --horizon 5 --json $OUT/fold-canonical_${input}_h5.json --no-picture
    $BIN eval --policy $preset $SET --suite fold-multistep --horizon 5 --json $OUT/fold-multistep_${input}_h5.json --trajectory docs/img/hac_fig55_${input}.png --no-picture
  fi
done
for input in gt estimated goal_points none; do
  preset=hac-smooth-$(echo $input | tr _ -)
  if has smooth $input; then
    for suite in smooth-crumpled smooth-flipped smooth-align; do
      for h in 5 10; do
        $BIN eval --policy $preset $SET --suite $suite --horizon $h --json $OUT/${suite}_${input}_h$h.json --no-picture
      done
    done
  fi
done
python3 scripts/figures/hac_tables.py $OUT
