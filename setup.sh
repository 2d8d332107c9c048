#!/usr/bin/env bash
# Set up Functional Clouds on a fresh machine and render the bundled demo.
#   ./setup.sh            -> .venv/ (Python 3.11: numpy, OpenEXR, pytest, bpy 4.2, this project
#                            editable), then out/cumulus.exr + out/cumulus.png, and
#                            out/demo.png rendered from the demo .blend through bpy
#   ./setup.sh --no-demo  -> only the environment
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(pwd)

find_python() {   # find_python 3.11 -> path of an interpreter of that version
  local v=$1 p
  if command -v pyenv >/dev/null 2>&1; then
    for p in $(pyenv versions --bare 2>/dev/null | grep -E "^${v//./\\.}(\.|$)" | sort -V -r); do
      if [ -x "$(pyenv root)/versions/$p/bin/python$v" ]; then
        echo "$(pyenv root)/versions/$p/bin/python$v"; return 0
      fi
    done
  fi
  for p in "python$v" python3; do
    if command -v "$p" >/dev/null 2>&1 && "$p" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$v'.split('.'))))"; then
      command -v "$p"; return 0
    fi
  done
  return 1
}

make_venv() {     # make_venv DIR VERSION PIP-ARGS...
  local dir=$1 ver=$2; shift 2
  local stamp="$dir/.fclouds-installed"
  local want="$*"
  if [ -x "$dir/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
    return 0
  fi
  local py
  py=$(find_python "$ver") || { echo "setup: Python $ver not found (install it, e.g. 'pyenv install $ver')" >&2; exit 1; }
  echo "setup: creating $dir with $py" >&2
  rm -rf "$dir"
  "$py" -m venv "$dir"
  "$dir/bin/python" -m pip install -q --upgrade pip
  "$dir/bin/python" -m pip install -q "$@"
  "$dir/bin/python" -m pip install -q --no-deps -e "$ROOT"
  echo "$want" > "$stamp"
}

# Blender 4.2 LTS ships numpy 1.26; the main environment matches it.
make_venv "$ROOT/.venv" 3.11 "numpy==1.26.4" "OpenEXR>=3.2,<4" "pytest>=7" "jsonschema>=4" "bpy==4.2.0"

if [ "${FCLOUDS_WITH_BPY5:-0}" = "1" ]; then
  # Blender 5.1+ (Python 3.13, numpy 2): the newest supported version, for the extension's tests.
  make_venv "$ROOT/.venv-bpy5" 3.13 "OpenEXR>=3.2,<4" "pytest>=7" "bpy==5.3.0"
fi

if [ "${1:-}" != "--no-demo" ]; then
  mkdir -p out
  "$ROOT/.venv/bin/fclouds" render examples/cumulus.json -o out/cumulus.exr -o out/cumulus.png --stats
  echo "setup: rendered out/cumulus.exr and out/cumulus.png"
  # the same through Blender (the bpy package, no Blender binary): a demo .blend with a cloud
  # composited over a Cycles scene, rendered headless by the extension's engine
  "$ROOT/.venv/bin/python" examples/make_demo_blend.py -o out/demo.blend
  "$ROOT/.venv/bin/fclouds" render-blend out/demo.blend -o out/demo.png
  echo "setup: rendered out/demo.png from out/demo.blend"
fi
