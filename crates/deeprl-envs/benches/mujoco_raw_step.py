"""HalfCheetah-v5's physics through MuJoCo's Python bindings, the rows of the Rust bench
`benches/mujoco.rs` (its side-by-side table) for comparison, plus Gymnasium's own env.

Same model XML (the vendored copy, identical to Gymnasium's), same frame skip (5), same
starting state (the model's initial state), same rows, interleaved in rounds so that a
changing load on the machine hits every row alike; the best round of each, in wall-clock
and in the thread's CPU time.

    python3 -m venv /tmp/mjvenv && /tmp/mjvenv/bin/pip install mujoco==3.17.0 gymnasium==1.4.0
    /tmp/mjvenv/bin/python crates/deeprl-envs/benches/mujoco_raw_step.py [STEPS]

Gymnasium's rows are skipped when gymnasium (with its `mujoco` extra) is not installed.
"""

import os
import sys
import time

import mujoco
import numpy as np

XML = os.path.join(os.path.dirname(__file__), "..", "assets", "mujoco", "half_cheetah.xml")
FRAME_SKIP = 5
EPISODE = 1000
POOL = 4096


def physics_loop(model, actions, random, rne):
    """`FRAME_SKIP` mj_step calls per env step, mj_resetData + mj_forward every EPISODE."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    t = 0

    def run(n):
        nonlocal t
        for _ in range(n):
            if random:
                data.ctrl[:] = actions[t % POOL]
            mujoco.mj_step(model, data, nstep=FRAME_SKIP)
            if rne:
                mujoco.mj_rnePostConstraint(model, data)
            t += 1
            if t % EPISODE == 0:
                mujoco.mj_resetData(model, data)
                mujoco.mj_forward(model, data)

    return run


def bare_loop(model):
    data = mujoco.MjData(model)

    def run(n):
        mujoco.mj_step(model, data, nstep=FRAME_SKIP * n)

    return run


def gymnasium_loop(actions, sample):
    import gymnasium as gym

    env = gym.make("HalfCheetah-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    t = 0

    def run(n):
        nonlocal t
        for _ in range(n):
            action = env.action_space.sample() if sample else actions[t % POOL]
            _, _, terminated, truncated, _ = env.step(action)
            t += 1
            if terminated or truncated:
                env.reset()

    return run


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 50_000
    model = mujoco.MjModel.from_xml_path(XML)
    o = model.opt
    print(
        f"HalfCheetah-v5 model options: timestep {o.timestep} integrator {o.integrator} solver {o.solver} "
        f"iterations {o.iterations} ls_iterations {o.ls_iterations} tolerance {o.tolerance:e} "
        f"disableflags {o.disableflags:#x} enableflags {o.enableflags:#x}; frame_skip {FRAME_SKIP}"
    )
    actions = np.random.default_rng(7).uniform(-1.0, 1.0, size=(POOL, model.nu)).astype(np.float32)
    rows = [
        ("bare mj_step, initial state, zero controls", "mj_step/s", bare_loop(model)),
        ("5 x mj_step, zero controls", "env steps/s", physics_loop(model, actions, False, False)),
        ("5 x mj_step, random controls", "env steps/s", physics_loop(model, actions, True, False)),
        ("5 x mj_step + mj_rnePostConstraint (Gymnasium)", "env steps/s", physics_loop(model, actions, True, True)),
    ]
    try:
        rows.append(("Gymnasium env.step, pre-drawn actions", "env steps/s", gymnasium_loop(actions, False)))
        rows.append(("Gymnasium env.step(action_space.sample())", "env steps/s", gymnasium_loop(actions, True)))
    except ImportError as e:
        print(f"Gymnasium's rows are skipped: {e}")
    rounds = 5
    chunk = max(steps // rounds, 1)
    best = [[0.0, 0.0] for _ in rows]
    for _ in range(rounds):
        for i, (_, unit, run) in enumerate(rows):
            count = chunk * (FRAME_SKIP if unit == "mj_step/s" else 1)
            wall, cpu = time.perf_counter(), time.thread_time()
            run(chunk)
            wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
            best[i][0] = max(best[i][0], count / wall)
            if cpu > 0:
                best[i][1] = max(best[i][1], count / cpu)
    print(f"| HalfCheetah-v5, Python, one thread ({rounds} interleaved rounds of {chunk}) | wall | CPU time | unit |")
    print("|---|---|---|---|")
    for (name, unit, _), (wall, cpu) in zip(rows, best):
        print(f"| {name} | {wall:.0f} | {cpu:.0f} | {unit} |")


if __name__ == "__main__":
    main()
