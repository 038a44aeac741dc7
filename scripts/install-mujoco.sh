#!/usr/bin/env bash
# Installs libmujoco 3.17.0 (the C library the `mujoco` feature of deeprl-envs links
# against) into .deps/mujoco/lib inside the project, taken from PyPI's `mujoco==3.17.0`
# wheel. Nothing is installed system-wide. Safe to run again: it does nothing when the
# library is already in place.
#
# Afterwards build with
#   MUJOCO_DYNAMIC_LINK_DIR="$PWD/.deps/mujoco/lib" cargo build --release --features deeprl-envs/mujoco
# (the path must be absolute). Binaries find the library through an embedded rpath.
set -euo pipefail

MUJOCO_VERSION=3.17.0
root="$(cd "$(dirname "$0")/.." && pwd)"
lib_dir="$root/.deps/mujoco/lib"
lib="$lib_dir/libmujoco.so.$MUJOCO_VERSION"

if [ -f "$lib" ] && [ -L "$lib_dir/libmujoco.so" ]; then
    echo "libmujoco $MUJOCO_VERSION already installed in $lib_dir"
    exit 0
fi

python="$(command -v python3 || command -v python || true)"
if [ -z "$python" ]; then
    echo "install-mujoco.sh: python3 (with pip) is needed to fetch the mujoco wheel from PyPI" >&2
    exit 1
fi

download_dir="$root/.deps/mujoco/wheel"
mkdir -p "$download_dir" "$lib_dir"
if ! ls "$download_dir"/mujoco-"$MUJOCO_VERSION"-*.whl >/dev/null 2>&1; then
    "$python" -m pip download --quiet --no-deps --only-binary=:all: "mujoco==$MUJOCO_VERSION" -d "$download_dir"
fi
wheel="$(ls "$download_dir"/mujoco-"$MUJOCO_VERSION"-*.whl | head -n 1)"

# Only the shared library is needed; the wheel's Python modules are not.
"$python" - "$wheel" "$lib" <<'EOF'
import shutil, sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
name = "mujoco/" + dest.rsplit("/", 1)[1]
with zipfile.ZipFile(wheel) as z, z.open(name) as src, open(dest + ".part", "wb") as out:
    shutil.copyfileobj(src, out)
EOF
mv "$lib.part" "$lib"
ln -sfn "libmujoco.so.$MUJOCO_VERSION" "$lib_dir/libmujoco.so"
echo "installed libmujoco $MUJOCO_VERSION in $lib_dir"
