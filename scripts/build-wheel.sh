#!/usr/bin/env bash
# Builds a wheel of the Python package that runs on other Linux machines as it is: with the
# MuJoCo tasks when libmujoco is in .deps/ (bash scripts/install-mujoco.sh), and libmujoco
# copied into the wheel (deeprl.libs/, the extension's rpath pointing there: maturin's
# auditwheel repair, which needs patchelf). Needs the .venv of scripts/install-python.sh, into
# which it adds patchelf. The wheel goes to dist/ (or $1); its path is the last line printed.
set -euo pipefail
cd "$(dirname "$0")/.."

OUT="$(realpath -m "${1:-dist}")"
if [ ! -x .venv/bin/maturin ]; then
    echo "build-wheel: no .venv/bin/maturin; run bash scripts/install-python.sh first" >&2
    exit 1
fi
echo "build-wheel: patchelf into .venv (maturin rewrites the extension's rpath with it)"
.venv/bin/python -m pip install --quiet --disable-pip-version-check --retries 10 --timeout 60 "patchelf==0.19.3.0"
FEATURES=()
if [ -e .deps/mujoco/lib/libmujoco.so ]; then
    FEATURES=(--features mujoco)
    echo "build-wheel: with the MuJoCo tasks; libmujoco goes into the wheel"
else
    echo "build-wheel: no libmujoco in .deps, so no MuJoCo tasks in the wheel"
fi
mkdir -p "$OUT"
# The manylinux tag is the newest this machine's glibc allows (auto-detected); repair copies the
# shared libraries outside that policy (libmujoco) into the wheel. Stripped: the release
# profile keeps debug info, which would make the wheel ten times larger.
(cd crates/deeprl-py && PATH="$PWD/../../.venv/bin:$PATH" ../../.venv/bin/maturin build --release --quiet \
    --strip --auditwheel repair "${FEATURES[@]}" --out "$OUT")
ls -t "$OUT"/deeprl-*.whl | head -1
