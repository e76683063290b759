#!/bin/sh
# Alternates clothcorr-nets' FlowNet3d bench and the PyTorch one (2 threads, SDPA and explicit
# attention), twice, printing the load before each round (the README's session-4 table).
# PY=path/to/python with torch + torch_geometric (default /work/pyref/bin/python, see README.md here).
PY=${PY:-/work/pyref/bin/python}
cd "$(dirname "$0")/../.."
cargo bench -p clothcorr-nets --bench models --no-run >/dev/null 2>&1
BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/models-* | grep -v "\.d$" | head -1)
for round in 1 2; do
  echo "== round $round $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  BENCH_REPS=21 $BIN flownet/40x40/b1 --bench
  BENCH_REPS=21 $BIN flownet/48x48/b1 --bench
  $PY scripts/reference/bench_torch.py flownet --threads 2 --sdpa 2>/dev/null | grep -E "b1"
  $PY scripts/reference/bench_torch.py flownet --threads 2 2>/dev/null | grep -E "b1"
done
echo "== end $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
