#!/bin/sh
# HAC-Cloth's TD3 update in clothcorr-rl (`cargo bench -p clothcorr-rl --bench td3`) beside the
# same update in PyTorch (bench_hac_torch.py --no-batch-norm, 2 threads), at widths ÷1, ÷2, ÷4
# and batches 16, 32, 64, printing the load before each half.
# PY=path/to/python with torch (default /work/pyref/bin/python). REPS: timed calls (default 5).
PY=${PY:-/work/pyref/bin/python}
REPS=${REPS:-5}
cd "$(dirname "$0")/../.."
cargo bench -p clothcorr-rl --bench td3 --no-run >/dev/null 2>&1
BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/td3-* | grep -v "\.d$" | head -1)
echo "== clothcorr-rl $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
BENCH_REPS=$REPS $BIN --bench
echo "== torch $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
$PY scripts/reference/bench_hac_torch.py --no-batch-norm --width-divisor 1,2,4 --batch 16,32,64 --threads 2 --runs $REPS 2>/dev/null
echo "== end $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
