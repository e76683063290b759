#!/bin/sh
# Alternates clothcorr-nets' CorrNet bench (corrnet/n400/b1, corrnet-small/n400/b1: forward and
# training step) with the same networks in PyTorch on 1 and 2 threads, twice, printing the load
# before each round. Our CorrNet runs on one thread whatever the pool (its d_k = 64 / 128
# attention takes gemm, and the DGCNN ops are serial), so it is run once per round.
# PY=path/to/python with torch (default /work/pyref/bin/python, see README.md here).
# BASE=path/to/an/older/models/bench/binary also runs that one in each round (before / after).
# REPS: timed calls per case on both sides (default 9).
PY=${PY:-/work/pyref/bin/python}
REPS=${REPS:-9}
cd "$(dirname "$0")/../.."
cargo bench -p clothcorr-nets --bench models --no-run >/dev/null 2>&1
BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/models-* | grep -v "\.d$" | head -1)
for round in 1 2; do
  echo "== round $round $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  for b in $BIN $BASE; do
    echo "-- $b"
    BENCH_REPS=$REPS $b corrnet/n400/b1 --bench
    BENCH_REPS=$REPS $b corrnet-small/n400/b1 --bench
  done
  for t in 1 2; do
    $PY scripts/reference/bench_torch.py corrnet --threads $t --runs $REPS 2>/dev/null
  done
done
echo "== end $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
