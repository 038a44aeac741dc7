"""Stable-Baselines3's PPO trained on deeprl's CartPole-v1 (a `gymnasium.Env` stepped in Rust),
next to the same PPO on Gymnasium's own CartPole-v1, both evaluated on deeprl's env.

Not part of CI (SB3 pulls torch). To run it:

    bash scripts/install-python.sh && bash scripts/build-wheel.sh
    python3 -m venv /tmp/sb3venv
    /tmp/sb3venv/bin/pip install stable-baselines3==2.9.2 gymnasium==1.4.0 dist/deeprl-*.whl
    /tmp/sb3venv/bin/python examples/sb3_ppo_on_deeprl_cartpole.py

Measured results are in BENCHMARKS.md ("Gymnasium environments from the CLI").
"""

import time

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy

import deeprl

STEPS = 100_000


def train(env: gym.Env, label: str) -> PPO:
    torch.manual_seed(0)
    model = PPO("MlpPolicy", env, seed=0, verbose=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=STEPS)
    print(f"{label}: {STEPS} steps in {time.perf_counter() - start:.1f} s")
    return model


def main() -> None:
    torch.set_num_threads(1)
    ours = train(deeprl.make("CartPole-v1"), "SB3 PPO on deeprl.make('CartPole-v1')")
    theirs = train(gym.make("CartPole-v1"), "SB3 PPO on gymnasium.make('CartPole-v1')")
    for label, model in (("deeprl-trained", ours), ("gymnasium-trained", theirs)):
        mean, std = evaluate_policy(model, deeprl.make("CartPole-v1"), n_eval_episodes=20, deterministic=True)
        print(f"{label} policy on deeprl's CartPole-v1: {mean:.1f} ± {std:.1f} over 20 episodes")


if __name__ == "__main__":
    main()
