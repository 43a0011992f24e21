#!/usr/bin/env bash
# Row (e) on the GPU host: `segwalk bench BENCH_ARGS... --end-to-end SWEEP` within $1 seconds,
# its results kept in runs/<sweep stem>_e2e and packed into $OUT (pieces under 15 MB, also once a
# minute meanwhile, so a call cut off still brings back its finished chunks; `segwalk resume`
# completes them, but then the row is lost: it times one whole run). Record: $OUT/<stem>_e2e.json.
# `segwalk report` runs on the host afterwards (device time is scarce).
# Usage on the device: scripts/gpu_end_to_end.sh SECONDS SWEEP.toml BENCH_ARGS...
# Prefix it with SEGWALK_SOURCE_COMMIT=<the host's `git rev-parse HEAD`>: the device's copy carries the
# landed main's .git, so records would name that commit (sweep/runtime.py git_info).
#   BENCH_ARGS: rows (a) at the sweep's chunk size and solver, e.g. --segments 3 --terrains rough
#   --batches 1000 --seconds 1 --skip-cpu --skip-bare --skip-feet-only --iterations 2 --ls-iterations 4
set -uo pipefail
limit=${1:?seconds}; sweep=${2:?sweep file}; shift 2
export XLA_FLAGS=--xla_gpu_triton_gemm_any=true
export MUJOCO_GL=disable  # .whl has no pyopengl (scripts/slim_wheels.py)
stem=$(basename "$sweep" .toml)
dir=runs/${stem}_e2e
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
pack() {
  [ -d "$dir" ] || return 0
  mkdir -p "$OUT/.next" && rm -f "$OUT"/.next/*
  tar cf - "$dir" 2>/dev/null | gzip -1 | split -b 15m - "$OUT/.next/${stem}_e2e.tgz."
  local rc=("${PIPESTATUS[@]}")  # tar 1: a file changed while read (a later pack has it whole)
  [ "${rc[0]}" -le 1 ] && [ "${rc[1]}" -eq 0 ] && [ "${rc[2]}" -eq 0 ] || return 0
  rm -f "$OUT/${stem}_e2e.tgz."* && mv "$OUT"/.next/* "$OUT"/ && rmdir "$OUT/.next"
}
(while sleep 60; do pack; done) & packer=$!
timeout -s INT "$limit" python3 -m segwalk_mjx.cli bench "$@" --end-to-end "$sweep" --end-to-end-out "$dir" \
  --out "$OUT/${stem}_e2e.json" 2>&1 | grep -v "import warp\|import mujoco_warp" | tee "$OUT/${stem}_e2e_log.txt"
echo "exit ${PIPESTATUS[0]}"
kill "$packer" 2>/dev/null; wait "$packer" 2>/dev/null
pack
ls -la "$OUT"
