#!/usr/bin/env bash
# One GPU call's worth of the open GPU work, in order, within $1 seconds: run or resume
# sweeps/paper.toml (results packed into $OUT as scripts/gpu_sweeps.sh does), then, with the
# time left, the benchmarks of scripts/gpu_bench.sh (records in $OUT).
# Usage on the device: scripts/gpu_session.sh SECONDS   (carry runs/paper_gpu to resume it, and
# runs/jax_cache, the compilation cache scripts/gpu_sweeps.sh packs with it, to skip compiles)
# Prefix it with SEGWALK_SOURCE_COMMIT=<the host's `git rev-parse HEAD`>: the device's copy carries the
# landed main's .git, so records would name that commit (sweep/runtime.py git_info).
set -uo pipefail
limit=${1:?seconds}
end=$((SECONDS + limit))
here=$(dirname "$0")
"$here/gpu_sweeps.sh" "$((limit - 30))" sweeps/paper.toml
if python3 -c "import json, sys; sys.exit(json.load(open('runs/paper_gpu/manifest.json'))['status'] != 'complete')"; then
  "$here/gpu_bench.sh" "$((end - SECONDS - 10))"
fi
