"""Gymnasium's own environments: the `deeprl` binary built with the `python` feature (the
README's test command builds it so) trains on them with `--env gym:ID` in the interpreter it
embeds, and `eval`, `train --resume` and `deeprl.load` make the env again from the run alone;
LunarLander with its zoo preset; Atari games with the DQN papers' preprocessing."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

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


def test_ppo_lands_gymnasiums_lunar_lander_with_its_zoo_preset(tmp_path):
    # zoo/ppo.toml's gym:LunarLander-v3 (RL-Zoo's settings) for 300k of its 1M steps: seed 0
    # lands at 186.6 here (random play scores about -180); the full budget is BENCHMARKS.md's.
    run = deeprl.train("ppo", env="gym:LunarLander-v3", steps=300_000, seed=0, runs_dir=str(tmp_path))
    assert run["eval_mean"] >= 100, run


def test_atari_games_come_preprocessed_and_a_lost_life_ends_only_the_learners_episode():
    from deeprl._gym_bridge import gym_factory

    adapter = gym_factory("ALE/Breakout-v5")()
    assert adapter.id == "gym:ALE/Breakout-v5"
    space = adapter.observation_space_dict
    assert space["shape"] == [4, 84, 84] and min(space["low"]) == 0 and max(space["high"]) == 255
    assert adapter.action_space_dict == {"kind": "discrete", "n": 4}
    obs = adapter.reset(7)
    assert obs.shape == (4 * 84 * 84,) and obs.dtype == np.float32
    ale = adapter.env.unwrapped.ale
    assert ale.lives() == 5
    rng = np.random.default_rng(0)
    rewards = set()
    for lives_left in (4, 3):
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated = adapter.step(int(rng.integers(4)))
            rewards.add(reward)
        assert terminated and ale.lives() == lives_left  # one life, not the game
        adapter.reset(None)
        assert ale.lives() == lives_left, "an unseeded reset continues the game"
    assert rewards <= {-1.0, 0.0, 1.0}, "rewards are clipped to their sign"
    adapter.reset(3)
    assert ale.lives() == 5, "a seeded reset starts a new game"
