#!/bin/sh
# CorrNet's Tables 5.6 and 5.7 analogues: `clothcorr train corr-error` on each held-out set, one
# JSON per row in out/corr/, then the markdown table (scripts/figures/corr_tables.py).
# W=weights (default models/corrnet_visible_400.safetensors); BIN=the clothcorr binary.
# The data folders are made by the `gen --kind corr` commands in models/MANIFEST.md.
set -e
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/clothcorr}
W=${W:-models/corrnet_visible_400.safetensors}
OUT=out/corr
mkdir -p $OUT
# Held-out splits (the last 10 %) of the training folder and of the mixed one; whole folders for
# the sets no network was trained on.
$BIN train corr-error --data data/corr/single-step-400 --weights $W --samples 200 --json $OUT/visible-400.json --picture docs/img/corrnet_fig58_single_step.png
$BIN train corr-error --data data/corr/single-step-400-complete --weights $W --samples 200 --val-fraction 1 --json $OUT/complete-400.json
$BIN train corr-error --data data/corr/single-step-2000 --weights $W --samples 100 --val-fraction 1 --points 2000 --json $OUT/visible-2000.json
$BIN train corr-error --data data/corr/mixed-400 --weights $W --samples 200 --val-fraction 1 --json $OUT/mixed-400.json --picture docs/img/corrnet_fig58.png
python3 scripts/figures/corr_tables.py $OUT
