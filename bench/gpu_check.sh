#!/usr/bin/env bash
# One-shot GPU check: builds the CUDA worker (bench/README.md, GPU build), compares every custom op and two
# training steps of each branch on the device with the CPU (`worker bench --check`, tolerances in its table),
# times inference and both steps at 640x192 batch 12 with candle and with PyTorch on the same device, times the
# copy of a step's exchanged maps to the host (f16, rounded on the device) and one prediction exchange of that
# size on loopback, and prints one table.
#
#   bash bench/gpu_check.sh                  on a GPU machine (nvcc 13.0 on PATH, CUDA_HOME, CUDA_COMPUTE_CAP)
#   DEVICE=cpu ONLY=small BATCH=2 ITERS=1 WORKER=target/debug/worker COORDINATOR=target/debug/coordinator \
#     bash bench/gpu_check.sh                the dry run: the same comparisons CPU against CPU, the same table
#
# Settings: DEVICE (cuda), ONLY (full = 640x192; small, default), BATCH (12), ITERS (5), PYTHON (python3 with
# torch; without it the PyTorch column is empty), WORKER / COORDINATOR (built in release here when unset),
# OUT (where the raw outputs go; a temporary directory by default). Exit status: 1 when the check fails.
set -euo pipefail
cd "$(dirname "$0")/.."
device=${DEVICE:-cuda}
only=${ONLY:-full}
batch=${BATCH:-12}
iters=${ITERS:-5}
python=${PYTHON:-python3}
out=${OUT:-$(mktemp -d)}
mkdir -p "$out"
if [ -z "${WORKER:-}" ] || [ -z "${COORDINATOR:-}" ]; then
  features=()
  [ "$device" = cpu ] || features=(--features cuda)
  cargo build --release --locked -p mdd-worker "${features[@]}"
  cargo build --release --locked -p mdd-coordinator
fi
worker=${WORKER:-target/release/worker}
coordinator=${COORDINATOR:-target/release/coordinator}
for bin in "$worker" "$coordinator"; do
  [ -x "$bin" ] || { echo "gpu_check: $bin is missing" >&2; exit 2; }
done

echo "== check: $device against cpu"
status=0
"$worker" bench --check --device "$device" | tee "$out/check.txt" || status=1
echo "== candle: $only b$batch on $device"
"$worker" bench --device "$device" --only "$only" --batch "$batch" --iters "$iters" | tee "$out/candle.txt"
echo "== pytorch: $only b$batch on $device"
if "$python" -c "import torch" 2>/dev/null; then
  "$python" bench/pytorch_bench.py --device "$device" --only "$only" --batch "$batch" --iters "$iters" \
    | tee "$out/pytorch.txt"
else
  echo "gpu_check: $python has no torch; the PyTorch column stays empty"
  : >"$out/pytorch.txt"
fi
echo "== exchange: b$batch at the configuration's size, loopback"
size=$(awk '!/^#/ && !/^measurement/ && NF > 1 { print $1; exit }' "$out/candle.txt")
"$coordinator" bench-exchange --batch "$batch" --width "${size%x*}" --height "${size#*x}" --iters "$((iters * 4))" \
  | tee "$out/exchange.txt"

# The table: every timed line of candle beside PyTorch's line of the same name, the exchange beside the
# steps, and the check's verdict.
awk -v device="$device" -v status="$status" '
  FILENAME != last { last = FILENAME; for (i = 1; i < ARGC; i++) if (ARGV[i] == FILENAME) file = i }
  /^#/ || /^measurement/ || /^what/ || NF < 2 { next }
  file == 1 { total++; if ($NF == "ok") passed++; next }
  file == 2 || file == 3 {
    ms = $NF; name = $0; sub(/[ \t]+[^ \t]+[ \t]*$/, "", name)
    if (file == 2) { order[++n] = name; candle[name] = ms } else { torch[name] = ms }
    if (name ~ / step$/ && file == 2) step[name] = ms
    if (name ~ / exchange copy$/ && file == 2) { cfg = name; sub(/ exchange copy$/, "", cfg); copy[cfg] = ms }
    next
  }
  file == 4 && /median/ { match($0, /median [0-9.]+/); exch = substr($0, RSTART + 7, RLENGTH - 7) }
  END {
    printf "\n# gpu_check on %s\n", device
    printf "%-40s %12s %12s %8s\n", "measurement", "candle ms", "pytorch ms", "ratio"
    for (i = 1; i <= n; i++) {
      k = order[i]; t = (k in torch) ? torch[k] : ""
      r = (t != "" && t > 0) ? sprintf("%.2f", candle[k] / t) : ""
      printf "%-40s %12s %12s %8s\n", k, candle[k], t, r
    }
    if (exch != "") {
      printf "%-40s %12s\n", "exchange (loopback, median)", exch
      # The share of a step with its exchange: the loopback round trip plus the copy of the maps to the host (the
      # copy is inside the step time).
      for (i = 1; i <= n; i++) if (order[i] in step) {
        cfg = order[i]; sub(/ (sup|unsup) step$/, "", cfg)
        printf "%-40s %11.1f%%\n", "exchange share, " order[i], 100 * (exch + copy[cfg]) / (exch + step[order[i]])
      }
    }
    printf "%-40s %12s\n", "check (" device " vs cpu)", passed + 0 "/" total + 0 " ok"
    if (status != 0) print "# the check FAILED: see " ARGV[1]
  }
' "$out/check.txt" "$out/candle.txt" "$out/pytorch.txt" "$out/exchange.txt" | tee "$out/table.txt"
exit "$status"
