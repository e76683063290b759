#!/bin/sh
# Alternates clothcorr-nets' FlowNet3d bench and the PyTorch one (2 threads, SDPA and explicit
# attention), twice, printing the load before each round (the README's session-4/5 tables).
# PY=path/to/python with torch + torch_geometric (default /work/pyref/bin/python, see README.md here).
# BASE=path/to/an/older/models/bench/binary also runs that one in each round (before / after).
PY=${PY:-/work/pyref/bin/python}
cd "$(dirname "$0")/../.."
cargo bench -p clothcorr-nets --bench models --no-run >/dev/null 2>&1
BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/models-* | grep -v "\.d$" | head -1)
for round in 1 2; do
  echo "== round $round $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  for b in $BIN $BASE; do
    echo "-- $b"
    BENCH_REPS=21 $b flownet/40x40/b1 --bench
    BENCH_REPS=21 $b flownet/48x48/b1 --bench
  done
  $PY scripts/reference/bench_torch.py flownet --threads 2 --sdpa 2>/dev/null | grep -E "b1"
  $PY scripts/reference/bench_torch.py flownet --threads 2 2>/dev/null | grep -E "b1"
done
echo "== end $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
