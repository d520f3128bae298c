#!/usr/bin/env bash
# Installs what exograsp needs on a fresh Debian machine: the system library open3d loads
# (libusb-1.0-0), EGL/OSMesa for MuJoCo's offscreen pictures, a .venv with Python 3.11, and
# the package with its test and benchmark extras in editable mode. Safe to run again: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing Debian's libusb-1.0-0 (needed by open3d)"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0
fi
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || ! ldconfig -p 2>/dev/null | grep -q 'libOSMesa.so'; then
    echo "[setup] installing EGL and OSMesa (MuJoCo's offscreen rendering for the experiment report)"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libegl1 libgl1-mesa-dri libosmesa6
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' || {
    echo "[setup] exograsp needs Python 3.11; found $("$PYTHON" --version)" >&2; exit 1; }

if [ ! -x .venv/bin/python ]; then
    echo "[setup] creating .venv"
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
echo "[setup] installing exograsp and its dependencies (first time: a few minutes, ~3 GB)"
.venv/bin/python -m pip install -q -e ".[test,bench]"
.venv/bin/python -c "import open3d, mujoco, pinocchio, zenoh, rerun" \
    || { echo "[setup] a dependency does not import; see the error above" >&2; exit 1; }
echo "[setup] ready"
