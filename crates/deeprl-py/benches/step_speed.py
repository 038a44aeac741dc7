"""Steps per second from Python, deeprl's CartPole-v1 against Gymnasium's own in the same
process (BENCHMARKS.md, "Stepping from Python"): one env.step, then a vector env of 4,096
copies (`deeprl.make_vec` against Gymnasium's numpy-vectorised CartPole).

    .venv/bin/python crates/deeprl-py/benches/step_speed.py
"""

import time

import gymnasium as gym
import numpy as np

import deeprl


def steps_per_second(env, n=100_000):
    env.reset(seed=0)
    start = time.perf_counter()
    for i in range(n):
        _, _, terminated, truncated, _ = env.step(i % 2)
        if terminated or truncated:
            env.reset()
    return n / (time.perf_counter() - start)


def vector_steps_per_second(env, n=300):
    env.reset(seed=0)
    actions = [np.zeros(env.num_envs, dtype=np.int64), np.ones(env.num_envs, dtype=np.int64)]
    start = time.perf_counter()
    for i in range(n):
        env.step(actions[i % 2])
    return n * env.num_envs / (time.perf_counter() - start)


if __name__ == "__main__":
    with open("/proc/cpuinfo") as f:
        cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "unknown CPU")
    print(f"CPU: {cpu}")
    rows = [
        ('deeprl.make("CartPole-v1")', deeprl.make("CartPole-v1")),
        ("Gymnasium CartPole-v1, unwrapped", gym.make("CartPole-v1", disable_env_checker=True).unwrapped),
        ('gymnasium.make("CartPole-v1")', gym.make("CartPole-v1")),
    ]
    for name, env in rows:
        print(f"{name:<36} {steps_per_second(env):>12,.0f} steps/s")
    vectors = [
        ('deeprl.make_vec("CartPole-v1", 4096)', deeprl.make_vec("CartPole-v1", 4096)),
        ("Gymnasium CartPoleVectorEnv, 4096", gym.make_vec("CartPole-v1", 4096, vectorization_mode="vector_entry_point")),
    ]
    for name, env in vectors:
        print(f"{name:<36} {vector_steps_per_second(env):>12,.0f} steps/s")
