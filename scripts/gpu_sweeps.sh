#!/usr/bin/env bash
# Run (or resume) several sweeps on the GPU host one after another within $1 seconds in all, then
# pack every results directory into $OUT in pieces under 15 MB.
# Usage on the device: scripts/gpu_sweeps.sh SECONDS SWEEP.toml [SWEEP.toml ...]
# Each sweep's directory is runs/<file stem>_gpu.
set -uo pipefail
limit=${1:?seconds}; shift
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
end=$((SECONDS + limit))
dirs=()
for sweep in "$@"; do
  dir=runs/$(basename "$sweep" .toml)_gpu; dirs+=("$dir")
  left=$((end - SECONDS)); [ "$left" -gt 20 ] || { echo "no time left for $sweep"; continue; }
  if [ -f "$dir/manifest.json" ]; then cmd=(resume "$dir"); else cmd=(run "$sweep" --out "$dir"); fi
  echo "== $sweep ($left s left)"
  timeout -s INT "$left" python3 -m segwalk_mjx.cli "${cmd[@]}" --device gpu --no-progress 2>&1 | grep -v "import warp\|import mujoco_warp"
  echo "exit ${PIPESTATUS[0]}"
  [ -f "$dir/trials.parquet" ] && python3 -m segwalk_mjx.cli report "$dir" 2>&1 | tail -2
done
tar cf - "${dirs[@]}" | gzip -1 | split -b 15m - "$OUT/sweeps_gpu.tgz."
ls -la "$OUT"
