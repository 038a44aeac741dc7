"""The wheel `scripts/build-wheel.sh` builds runs from another folder on its own: libmujoco
travels inside it (the extension's rpath points into the wheel, not at this checkout's .deps/)."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def test_the_wheel_carries_libmujoco_and_imports_from_another_folder(tmp_path):
    if not (ROOT / ".deps/mujoco/lib/libmujoco.so").exists():
        pytest.skip("libmujoco is not installed in .deps (bash scripts/install-mujoco.sh)")
    built = subprocess.run(["bash", str(ROOT / "scripts/build-wheel.sh"), str(tmp_path / "dist")],
                           capture_output=True, text=True, timeout=900)
    assert built.returncode == 0, built.stderr
    wheel = built.stdout.strip().splitlines()[-1]
    names = zipfile.ZipFile(wheel).namelist()
    assert any("libmujoco" in n for n in names), names

    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), wheel],
                   check=True, timeout=300)
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "MUJOCO_DYNAMIC_LINK_DIR")}
    env["PYTHONPATH"] = str(site)  # ahead of the editable install in .venv
    probe = (
        "import sys, deeprl\n"
        "assert deeprl.__file__.startswith(sys.argv[1]), deeprl.__file__\n"
        "env = deeprl.make('HalfCheetah-v5')\n"
        "obs, _ = env.reset(seed=0)\n"
        "obs, reward, *_ = env.step(env.action_space.sample())\n"
        "print(obs.shape[0], 'HalfCheetah-v5' in deeprl.env_ids())\n"
    )
    run = subprocess.run([sys.executable, "-c", probe, str(site)], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert run.returncode == 0 and run.stdout.split() == ["17", "True"], run.stderr
    # The loader finds libmujoco inside the installed wheel, not in this checkout.
    extension = next(site.glob("deeprl/_deeprl*.so"))
    ldd = subprocess.run(["ldd", str(extension)], capture_output=True, text=True, env=env).stdout
    line = next(l for l in ldd.splitlines() if "libmujoco" in l)
    assert str(site) in line and ".deps" not in line, ldd
