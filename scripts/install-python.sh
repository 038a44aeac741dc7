#!/usr/bin/env bash
# Builds the Python package into a virtual environment inside the project (.venv/): creates
# the venv if it is missing, installs maturin and the test dependencies (numpy, gymnasium,
# pytest, ray for the `deeprl.distributed` launcher's test, box2d + pygame for LunarLander,
# ale-py + opencv for the Atari preprocessing) from PyPI, then `maturin develop --release` compiles deeprl-py against the
# workspace's target/ and installs `import deeprl` into the venv. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "install-python: creating .venv with $("$PYTHON" --version)"
    "$PYTHON" -m venv .venv
fi
echo "install-python: maturin, numpy, gymnasium, pytest, ray, box2d, pygame, ale-py, opencv into .venv"
# Pinned to the versions the tests last passed with, so a release on PyPI cannot change a CI run;
# pip retries a dropped connection rather than failing the run.
.venv/bin/python -m pip install --quiet --disable-pip-version-check --retries 10 --timeout 60 \
    "maturin==1.16.0" "numpy==2.4.6" "gymnasium==1.4.0" "pytest==9.2.0" "ray==2.61.0" \
    "box2d==2.3.10" "pygame==2.6.1" "ale-py==0.12.1" "opencv-python-headless==5.1.0.95"
# The MuJoCo tasks come along when libmujoco is in the project (scripts/install-mujoco.sh).
FEATURES=()
if [ -e .deps/mujoco/lib/libmujoco.so ] || [ -e .deps/mujoco/lib/libmujoco.dylib ]; then
    FEATURES=(--features mujoco)
    echo "install-python: building deeprl-py (release, with the MuJoCo tasks) into .venv"
else
    echo "install-python: building deeprl-py (release; no libmujoco in .deps, so no MuJoCo tasks) into .venv"
fi
(cd crates/deeprl-py && VIRTUAL_ENV="$PWD/../../.venv" ../../.venv/bin/maturin develop --release --quiet "${FEATURES[@]}")
.venv/bin/python -c "import deeprl; print('install-python: deeprl', len(deeprl.env_ids()), 'environments,', len(deeprl.algorithms()), 'algorithms')"
