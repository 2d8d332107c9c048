#!/usr/bin/env bash
# Run the whole test suite (sets up the environments first if needed).
set -euo pipefail
cd "$(dirname "$0")"
FCLOUDS_WITH_BPY5=1 ./setup.sh --no-demo
# the Blender tests run in subprocesses, once per bpy version: 4.2 (oldest) and 5.3 (newest)
export FCLOUDS_BPY_PYTHONS="$PWD/.venv/bin/python:$PWD/.venv-bpy5/bin/python"
exec .venv/bin/python -m pytest "$@"
