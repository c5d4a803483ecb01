#!/usr/bin/env bash
# One-command setup on a fresh Debian/Ubuntu machine: the system packages the stack needs, then a virtual
# environment in the checkout (.venv) with the project and its test extras. Idempotent: when the venv already
# matches pyproject.toml nothing is reinstalled.
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d needs libusb; MuJoCo's offscreen rendering (MUJOCO_GL=egl) needs Mesa's EGL.
SYSTEM_PACKAGES=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgles2)
missing=()
for pkg in "${SYSTEM_PACKAGES[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing system packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), "egolake needs Python 3.11"' \
  || { echo "bootstrap: Python 3.11 is required (set PYTHON=/path/to/python3.11)" >&2; exit 1; }

stamp=.venv/.egolake-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
  echo "bootstrap: .venv is up to date"
  exit 0
fi
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
echo "bootstrap: installing egolake and its dependencies into .venv (several GB on first run, a few minutes)"
.venv/bin/python -m pip install -q -e '.[test]'
.venv/bin/python -m pip check
echo "$want" > "$stamp"
echo "bootstrap: done"
