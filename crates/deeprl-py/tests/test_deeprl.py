"""The Python package as a user runs it: Gymnasium's own checker on every environment, the
registry entry point, bad input as exceptions, and training, loading and evaluating an agent."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import deeprl


@pytest.mark.parametrize("env_id", deeprl.env_ids())
def test_gymnasium_checker_passes_for_every_env(env_id):
    env = deeprl.make(env_id, render_mode="rgb_array" if deeprl.make(env_id).metadata["render_modes"] else None)
    check_env(env, skip_render_check=False)


def test_gymnasium_make_reaches_every_env_through_the_registry():
    for env_id in deeprl.env_ids():
        env = gym.make(f"deeprl/{env_id}")
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs), env_id


def test_episodes_match_the_rust_env_and_seeding_is_gymnasiums():
    env = deeprl.make("CartPole-v1")
    first, _ = env.reset(seed=42)
    again, _ = env.reset(seed=42)
    np.testing.assert_array_equal(first, again)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(1)
        total += reward
        steps += 1
        if terminated or truncated:
            break
    assert terminated and 5 <= steps < 50 and total == steps
    frame = deeprl.make("CartPole-v1", render_mode="rgb_array")
    frame.reset(seed=0)
    image = frame.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


def test_bad_input_raises_clear_errors():
    env = deeprl.make("CartPole-v1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="integer action"):
        env.step(0.5)
    with pytest.raises(ValueError, match="out of range|invalid action"):
        env.step(7)
    pendulum = deeprl.make("Pendulum-v1")
    pendulum.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        pendulum.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN|finite|invalid"):
        pendulum.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="unknown|NoSuchEnv"):
        deeprl.make("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="option"):
        deeprl.make("FrozenLake-v1", no_such_option=1)
    env.close()
    with pytest.raises(ValueError, match="closed"):
        env.reset()
    with pytest.raises(ValueError, match="unknown config key"):
        deeprl.train("ppo", env="CartPole-v1", steps=10, config={"no_such_key": 1})


def test_ppo_trained_from_python_solves_cart_pole_and_loads_back(tmp_path):
    run = deeprl.train("ppo", env="CartPole-v1", seed=1, runs_dir=str(tmp_path), eval_episodes=5)
    assert run["steps"] >= 50_000 and run["eval_mean"] >= 475, run
    agent = deeprl.load(run["run_dir"])
    assert agent.algo == "ppo"
    env = deeprl.make("CartPole-v1")
    obs, _ = env.reset(seed=5)
    batch = np.stack([obs, obs * 0.5, obs * 0.0])
    actions = agent.predict(batch)
    assert actions.shape == (3, 1) and set(np.unique(actions)) <= {0.0, 1.0}
    assert agent.predict(obs).shape == (1,)
    total = 0.0
    while True:
        obs, reward, terminated, truncated, _ = env.step(int(agent.predict(obs)[0]))
        total += reward
        if terminated or truncated:
            break
    assert total >= 475
    report = agent.evaluate(episodes=3)
    assert report["mean"] >= 475 and len(report["returns"]) == 3
    with pytest.raises(ValueError, match="observations of 3 values"):
        agent.predict(np.zeros((2, 3), dtype=np.float32))


def test_transfer_from_python_scores_zero_shot_and_randomises_parameters(tmp_path):
    source = deeprl.train("ppo", env="CartPole-v1", steps=4000, runs_dir=str(tmp_path), eval_episodes=2)
    tuned = deeprl.train("ppo", env="CartPole-v1", steps=2000, runs_dir=str(tmp_path), eval_episodes=2,
                         init_from=source["run_dir"], reinit=["pi.2"], randomize={"length": (0.4, 0.6)})
    assert tuned["zero_shot_mean"] is not None and len(tuned["transferred"]) == 10, tuned
    with open(f"{tuned['run_dir']}/randomization.csv") as f:
        assert f.readline().strip() == "episode,length"
    told = deeprl.train("ppo", env="Navigation2D-v0", steps=2000, runs_dir=str(tmp_path), eval_episodes=2,
                        randomize={"goal_x": (-0.5, 0.5), "goal_y": 0.2}, context=True)
    assert deeprl.load(told["run_dir"]).predict(np.zeros(4, dtype=np.float32)).shape == (2,)
    with pytest.raises(ValueError, match="no physical parameter `mass`"):
        deeprl.train("ppo", env="CartPole-v1", steps=1000, runs_dir=str(tmp_path), randomize={"mass": 2})
    with pytest.raises(ValueError, match="give \\(low, high\\)"):
        deeprl.train("ppo", env="CartPole-v1", steps=1000, runs_dir=str(tmp_path), randomize={"length": (1, 2, 3)})


def test_bootstrapped_dqn_explores_deep_sea_from_python_with_env_options(tmp_path):
    # Seed 0 solves DeepSea-10 by episode 102 of 300 (as `deeprl train boot_dqn`).
    run = deeprl.train("boot_dqn", env="DeepSea-v0", steps=3000, env_options={"size": 10}, runs_dir=str(tmp_path))
    assert run["eval_mean"] > 0.9, run
    agent = deeprl.load(run["run_dir"])
    assert agent.algo == "boot_dqn"
    env = gym.make("deeprl/DeepSea-v0", size=10)
    obs, _ = env.reset(seed=2)
    total = 0.0
    for _ in range(10):
        obs, reward, terminated, truncated, _ = env.step(int(agent.predict(obs)[0]))
        total += reward
        if terminated or truncated:
            break
    assert abs(total - 0.99) < 1e-6, total


def test_guided_policy_search_runs_from_python_on_the_lq_task(tmp_path):
    # The zoo preset (a linear policy, 16,000 steps, under a second): -6.5 over the evaluation
    # episodes, as `deeprl train gps --env LinearGaussian-v0`; doing nothing costs about -1,400.
    run = deeprl.train("gps", env="LinearGaussian-v0", runs_dir=str(tmp_path))
    assert run["eval_mean"] > -8.0, run
    agent = deeprl.load(run["run_dir"])
    assert agent.algo == "gps"
    assert agent.predict(np.array([1.0, 0.0], dtype=np.float32)).shape == (1,)


def test_skew_fit_learns_goals_without_reward_from_python(tmp_path):
    # The goal-less U maze (env option goal=false): two VAE refits in 3,000 steps, the goal
    # entropy logged; the agent loads back and pursues its eval goal on plain observations.
    run = deeprl.train("skew_fit", env="PointMaze-v0", steps=3000, env_options={"goal": False},
                       config={"vae_steps": 20}, runs_dir=str(tmp_path), eval_episodes=1)
    metrics = (Path(run["run_dir"]) / "metrics.csv").read_text()
    assert metrics.count("train/goal_entropy") >= 2, metrics[:200]
    agent = deeprl.load(run["run_dir"])
    assert agent.algo == "skew_fit"
    assert agent.predict(np.array([1.5, 1.5], dtype=np.float32)).shape == (2,)

def test_meta_learners_run_from_python_and_pearl_adapts_to_a_new_goal():
    # The Rust test's run (seed 0, 40 rounds on the semicircle of goals): one episode of
    # context takes a fresh goal from about -48 to -24.
    record = deeprl.meta("navigation", method="pearl", iterations=40)
    returns = record["outcome"]["returns"]
    assert record["config"]["goals"] == "semicircle" and len(returns) == 3
    assert returns[1] > returns[0] + 15, returns
    bandit = deeprl.meta("bandit", iterations=2, config={"trials_per_batch": 8, "eval_trials": 4})
    assert [c["strategy"] for c in bandit["outcome"]["curves"]] == ["rl2", "thompson", "ucb", "uniform"]
    maml = deeprl.meta("sinusoid", method="first_order", iterations=2, config={"eval_tasks": 2})
    assert len(maml["outcome"]["curve"]["mse"]) == maml["config"]["eval_steps"] + 1
    with pytest.raises(ValueError, match="one of maml, first_order, pretrained, pearl"):
        deeprl.meta("navigation", method="reptile")
    with pytest.raises(ValueError, match="latent_dim must be at least 1"):
        deeprl.meta("navigation", method="pearl", config={"latent_dim": 0})


def test_ppo_trains_on_gymnasiums_own_cart_pole(tmp_path):
    # Gymnasium's CartPole-v1, stepped in Python by the Rust learner.
    run = deeprl.train("ppo", env="gym:CartPole-v1", seed=1, runs_dir=str(tmp_path), eval_episodes=5)
    assert run["eval_mean"] >= 475, run
    agent = deeprl.load(run["run_dir"], env="gym:CartPole-v1")
    assert agent.evaluate(episodes=3)["mean"] >= 475
    # The run records `gym:CartPole-v1`, so loading it makes the env again by itself...
    assert deeprl.load(run["run_dir"]).evaluate(episodes=1)["mean"] >= 475
    # ...which a factory's env cannot be.
    factory_run = deeprl.train("ppo", env=lambda: gym.make("CartPole-v1"), steps=256, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="custom environment"):
        deeprl.load(factory_run["run_dir"]).evaluate(episodes=1)


class _Raises(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        raise RuntimeError("the simulator broke")


class _DictObs(_Raises):
    observation_space = gym.spaces.Dict({"a": gym.spaces.Discrete(2)})


def test_python_env_problems_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="the simulator broke"):
        deeprl.train("dqn", env=_Raises, steps=300, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="observation space Dict"):
        deeprl.train("ppo", env=_DictObs, steps=100, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="expected a gymnasium.Env"):
        deeprl.train("ppo", env=lambda: object(), steps=100, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="not a deeprl id and not registered with Gymnasium"):
        deeprl.train("ppo", env="NoSuchGymEnv-v9", steps=100, runs_dir=str(tmp_path))
    with pytest.raises(ValueError, match="Discrete|Box|action space"):
        deeprl.train("sac", env="gym:CartPole-v1", steps=100, runs_dir=str(tmp_path))


def test_the_mujoco_tasks_come_with_the_package_when_libmujoco_is_installed():
    # scripts/install-python.sh builds with the `mujoco` feature when install-mujoco.sh has run
    # (the README's test command runs it first); the checker test above then covers them.
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[3]
    if not (root / ".deps/mujoco/lib/libmujoco.so").exists():
        pytest.skip("libmujoco is not installed in .deps (bash scripts/install-mujoco.sh)")
    tasks = {"Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Humanoid-v5", "InvertedDoublePendulum-v5",
             "InvertedPendulum-v5", "Reacher-v5", "Swimmer-v5", "Walker2d-v5"}
    assert tasks <= set(deeprl.env_ids())
    env = gym.make("deeprl/Hopper-v5")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (11,) and env.action_space.shape == (3,)
