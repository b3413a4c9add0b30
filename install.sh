#!/usr/bin/env bash
# Installs everything sogt needs on a fresh Debian/Ubuntu machine: the system libLLVM that
# drjit's CPU backend loads (>= 16), then sogt itself with its test dependencies, the Ray
# backend, the PyTorch trainer and what the benchmarks score with.
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
if command -v apt-get >/dev/null 2>&1; then
  echo "install.sh: installing libllvm19 with apt (drjit's CPU backend needs libLLVM >= 16)..."
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq libllvm19 >/dev/null
else
  echo "install.sh: no apt-get; install libLLVM >= 16 yourself and set DRJIT_LIBLLVM_PATH" >&2
fi
echo "install.sh: installing sogt and its dependencies with pip (Mitsuba, PyTorch: a few GB, several minutes)..."
python3 -m pip install -q -e ".[test,ray,train,bench]"
echo "install.sh: done; run the tests with: python3 -m pytest"
