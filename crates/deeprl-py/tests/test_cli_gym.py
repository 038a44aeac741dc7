"""The `deeprl` binary built with the `python` feature (the README's test command builds it so):
`--env gym:ID` trains on Gymnasium's own env in the interpreter the binary embeds, and `eval`,
`train --resume` and `deeprl.load` make that env again from the run alone."""

import json
import os
import subprocess
import sys
from pathlib import Path

import deeprl

ROOT = Path(__file__).resolve().parents[3]
BINARY = ROOT / "target" / "release" / "deeprl"


def _deeprl(*args: str, venv: str = sys.prefix) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["VIRTUAL_ENV"] = venv  # what `source .venv/bin/activate` sets
    assert BINARY.exists(), f"no {BINARY}: cargo build --release -p deeprl-cli --features python"
    return subprocess.run([str(BINARY), *args], capture_output=True, text=True, env=env, timeout=600)


def test_the_cli_trains_on_gymnasiums_cart_pole_then_evaluates_and_resumes_the_run(tmp_path):
    out = _deeprl("train", "ppo", "--env", "gym:CartPole-v1", "--steps", "20000", "--runs-dir", str(tmp_path),
                  "--eval-episodes", "5", "--quiet")
    assert out.returncode == 0, out.stderr
    done = json.loads(out.stdout.strip().splitlines()[-1])
    assert done["eval_mean_return"] >= 475, done
    run = done["run_dir"]
    assert json.loads((Path(run) / "train.json").read_text())["env_id"] == "gym:CartPole-v1"

    ev = _deeprl("eval", run, "--episodes", "3", "--json")
    assert ev.returncode == 0, ev.stderr
    report = json.loads(ev.stdout)
    assert report["env_id"] == "gym:CartPole-v1" and report["mean"] >= 475, report

    resumed = _deeprl("train", "--resume", run, "--steps", "24000", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["steps"] >= 24000

    # The Python package reads the same run and makes its env again without being told.
    assert deeprl.load(run).evaluate(episodes=2)["mean"] >= 475

    other = _deeprl("eval", run, "--env", "gym:Acrobot-v1")
    assert other.returncode != 0 and "same spaces" in other.stderr, other.stderr


def test_the_cli_says_what_is_wrong_with_a_gymnasium_env(tmp_path):
    unknown = _deeprl("train", "ppo", "--env", "gym:CartPol-v1", "--runs-dir", str(tmp_path))
    assert unknown.returncode != 0 and "Gymnasium has no such id" in unknown.stderr, unknown.stderr
    assert "CartPole-v1" in unknown.stderr  # the close match
    wrong_space = _deeprl("train", "sac", "--env", "gym:CartPole-v1", "--runs-dir", str(tmp_path))
    assert wrong_space.returncode != 0 and "continuous (Box) action space" in wrong_space.stderr
    options = _deeprl("train", "ppo", "--env", "gym:CartPole-v1", "--option", "length=2", "--runs-dir", str(tmp_path))
    assert options.returncode != 0 and "--option" in options.stderr
    (tmp_path / "other-venv").mkdir()
    wrong_venv = _deeprl("train", "ppo", "--env", "gym:CartPole-v1", "--runs-dir", str(tmp_path),
                         venv=str(tmp_path / "other-venv"))
    assert wrong_venv.returncode != 0 and "another Python" in wrong_venv.stderr, wrong_venv.stderr
    assert not any(p.name.startswith("ppo-") for p in tmp_path.iterdir())  # no half-made runs
