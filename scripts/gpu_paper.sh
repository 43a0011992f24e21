#!/usr/bin/env bash
# Run (or resume) sweeps/paper.toml on the GPU host for at most $1 seconds, then pack the results
# directory (without time series beyond the kept ones) into $OUT in pieces under 15 MB.
# Usage on the device: scripts/gpu_paper.sh SECONDS [DIR]   (DIR default runs/paper_gpu)
set -uo pipefail
limit=${1:-540}; dir=${2:-runs/paper_gpu}
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
if [ -f "$dir/manifest.json" ]; then cmd=(resume "$dir"); else cmd=(run sweeps/paper.toml --out "$dir"); fi
timeout -s INT "$limit" python3 -m segwalk_mjx.cli "${cmd[@]}" --device gpu --no-progress 2>&1 | grep -v "import warp\|import mujoco_warp"
echo "exit ${PIPESTATUS[0]}"
python3 -m segwalk_mjx.cli status "$dir" 2>&1 | grep -v "import warp\|import mujoco_warp"
if [ -f "$dir/trials.parquet" ]; then python3 -m segwalk_mjx.cli report "$dir" 2>&1 | tail -3; fi
tar cf - "$dir" | gzip -1 | split -b 15m - "$OUT/paper_gpu.tgz."
ls -la "$OUT"
