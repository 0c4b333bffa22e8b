#!/usr/bin/env bash
# The README's Performance table: for each configuration, `worker bench` then `bench/pytorch_bench.py`
# (2 threads each), the whole sequence ROUNDS times in alternation, so that drift on a shared machine hits
# both columns alike, with each process's peak RSS. Build first: cargo build --release -p mdd-worker; PyTorch: pip install torch.
# Usage: [PYTHON=python3] [ROUNDS=3] [ITERS=3] [THREADS=2] bash bench/side_by_side.sh [full full-b1 small default]
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
rounds=${ROUNDS:-3}
iters=${ITERS:-3}
threads=${THREADS:-2}
configs=("$@")
[ ${#configs[@]} -gt 0 ] || configs=(full full-b1 small default)
worker=target/release/worker
[ -x "$worker" ] || { echo "$worker is missing: cargo build --release -p mdd-worker" >&2; exit 1; }
"$python" -c "import torch" 2>/dev/null || { echo "$python has no torch: pip install torch" >&2; exit 1; }
load() { cut -d' ' -f1-3 /proc/loadavg; }
# The command's stdout, then its peak resident memory (the whole process: inference and both steps) where GNU
# time is installed (Debian's package `time`).
rss() {
  if [ -x /usr/bin/time ]; then
    /usr/bin/time -f "peak RSS %M KiB" -o /dev/stdout "$@" 2>/dev/null
  else
    "$@" 2>/dev/null
  fi
}
echo "== start $(date -u) load $(load)"
for round in $(seq 1 "$rounds"); do
  for only in "${configs[@]}"; do
    echo "== round $round candle $only load $(load)"
    RAYON_NUM_THREADS=$threads rss "$worker" bench --only "$only" --iters "$iters" | grep -E "inference|step|peak"
    echo "== round $round pytorch $only load $(load)"
    rss "$python" bench/pytorch_bench.py --threads "$threads" --only "$only" --iters "$iters" | grep -E "inference|step|peak"
  done
done
echo "== end $(date -u) load $(load)"
