#!/usr/bin/env bash
# GPU readiness check (benchmarks/gpu_check.py) under a hard 8-minute limit; figures go to ${1:-gpu_check.json}.
# On a fresh CUDA machine: make install (or the package and its test extras), then: bash benchmarks/gpu_check.sh
# On one that reaches no package registry: make gpu-wheels here, carry .cache/gpu-wheels (GPU_WHEELS) with the
# working tree; this script installs those wheels into a scratch folder put on PYTHONPATH (no registry, no deps
# resolved: the machine's torch and numpy stay). Without the envs extra there, the DMC smoke run is left out.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"
PYTHON="${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}"
WHEELS="${GPU_WHEELS:-.cache/gpu-wheels}"
EXTRA=()
if [ -d "$WHEELS" ]; then
  SCRATCH="${GPU_SCRATCH:-${TMPDIR:-/tmp}/sb3-dsr-gpu-site}"
  rm -rf "$SCRATCH"
  start=$SECONDS
  "$PYTHON" -m pip install -q --no-index --no-deps --find-links "$WHEELS" --target "$SCRATCH" "$WHEELS"/*.whl
  echo "installed $(ls "$WHEELS"/*.whl | wc -l) wheels from $WHEELS into $SCRATCH in $((SECONDS - start)) s"
  export PYTHONPATH="$SCRATCH:$PWD${PYTHONPATH:+:$PYTHONPATH}"
  if ! missing=$("$PYTHON" -c "from sb3_dsr.extras import missing_modules as m; print(*m('envs')); raise SystemExit(bool(m('envs')))"); then
    echo "the envs extra is missing ($missing): no DMC smoke run (--smoke-seconds 0)"
    EXTRA=(--smoke-seconds 0)
  fi
fi
timeout --signal=INT 480 "$PYTHON" benchmarks/gpu_check.py --out "${1:-gpu_check.json}" "${EXTRA[@]}" "${@:2}"
