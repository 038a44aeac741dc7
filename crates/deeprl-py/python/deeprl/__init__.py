"""deeprl from Python: the toolkit's environments as Gymnasium environments, and its
agents trained, loaded and evaluated from Python.

    import deeprl, gymnasium as gym
    env = deeprl.make("CartPole-v1")              # a gymnasium.Env stepped in Rust
    env = gym.make("deeprl/CartPole-v1")          # the same, through Gymnasium's registry
    run = deeprl.train("ppo", env="CartPole-v1", steps=50_000, seed=1)
    agent = deeprl.load(run["run_dir"])
    actions = agent.predict(observations)          # batched over numpy arrays
    agent.evaluate(episodes=10)

Runs, metrics and checkpoints are the CLI's (`deeprl eval RUN` reads what `train` wrote).
"""

from __future__ import annotations

import copy
import json
import os
from typing import Any, Callable, Mapping, Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _deeprl
from ._gym_bridge import PythonEnvAdapter, gym_factory

__all__ = ["DeeprlEnv", "DeeprlVecEnv", "Agent", "make", "make_vec", "train", "meta", "actor", "load", "env_ids", "algorithms", "register_envs"]

env_ids = _deeprl.env_ids
algorithms = _deeprl.algorithms


def _option_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(_option_text(v) for v in value)
    return str(value)


def _config_text(value: Any) -> str:
    """A Python value as the TOML text `--set key=value` takes."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_config_text(v) for v in value) + "]"
    if isinstance(value, str):
        return value
    raise ValueError(f"config value {value!r}: expected a bool, number, string or list")


def _space(d: Mapping[str, Any]) -> spaces.Space:
    kind = d["kind"]
    if kind == "discrete":
        return spaces.Discrete(d["n"])
    if kind == "box":
        shape = tuple(d["shape"])
        low = np.asarray(d["low"], dtype=np.float32).reshape(shape)
        high = np.asarray(d["high"], dtype=np.float32).reshape(shape)
        return spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)
    if kind == "multi_discrete":
        return spaces.MultiDiscrete(d["nvec"])
    if kind == "multi_binary":
        return spaces.MultiBinary(d["n"])
    raise ValueError(f"unknown space kind {kind!r}")


class DeeprlEnv(gym.Env):
    """A registered deeprl environment as a `gymnasium.Env`; every step runs in Rust.

    Seeding follows Gymnasium: `reset(seed=s)` reseeds the environment's generator, `reset()`
    continues it. `render_mode="rgb_array"` makes `render()` return an `H × W × 3` uint8 frame
    (for the environments that draw themselves).
    """

    def __init__(self, env_id: str, render_mode: Optional[str] = None, **options: Any) -> None:
        self._env = _deeprl.Env(env_id, {k: _option_text(v) for k, v in options.items()})
        self.env_id = env_id
        self.observation_space = _space(self._env.observation_space())
        self.action_space = _space(self._env.action_space())
        modes = ["rgb_array"] if self._env.can_render() else []
        self.metadata = {"render_modes": modes, "render_fps": 30}
        if render_mode is not None and render_mode not in modes:
            raise ValueError(f"{env_id}: render_mode {render_mode!r} is not supported (supported: {modes})")
        self.render_mode = render_mode
        spec = self._env.spec()
        self.reward_threshold = spec["reward_threshold"]
        self.max_episode_steps = spec["max_episode_steps"]

    def _observation(self, flat: np.ndarray):
        space = self.observation_space
        if isinstance(space, spaces.Discrete):
            return int(flat[0])
        if isinstance(space, spaces.Box):
            return flat.reshape(space.shape)
        return flat.astype(space.dtype)

    def _action(self, action: Any):
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            array = np.asarray(action)
            if array.size != 1 or not np.issubdtype(array.dtype, np.integer):
                raise ValueError(f"{self.env_id}: expected one integer action for {space}, got {action!r}")
            return int(array.reshape(()))
        array = np.asarray(action, dtype=np.float64 if isinstance(space, spaces.Box) else np.int64)
        if array.shape != space.shape:
            raise ValueError(f"{self.env_id}: expected an action of shape {space.shape}, got {array.shape}")
        return array.ravel().tolist()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None and seed < 0:
            raise ValueError(f"seed must be non-negative, got {seed}")
        return self._observation(self._env.reset(seed)), {}

    def step(self, action: Any):
        obs, reward, terminated, truncated = self._env.step(self._action(action))
        return self._observation(obs), float(reward), bool(terminated), bool(truncated), {}

    def render(self):
        if self.render_mode is None:
            return None
        return self._env.render()

    def close(self) -> None:
        self._env.close()


def make(env_id: str, render_mode: Optional[str] = None, **options: Any) -> DeeprlEnv:
    """The registered environment `env_id` (with its time limit) as a `gymnasium.Env`;
    `options` are its Gymnasium keyword arguments (e.g. `map_name="8x8"`)."""
    return DeeprlEnv(env_id, render_mode=render_mode, **options)


class DeeprlVecEnv(gym.vector.VectorEnv):
    """`num_envs` copies of a registered environment as a `gymnasium.vector.VectorEnv`,
    stepped in one Rust call (no per-env Python work) with Gymnasium 1.x's next-step autoreset:
    a copy whose episode ended returns its final observation, and the next `step` resets it
    (its action ignored) with reward 0 and both flags false. Arrays are fresh each call.

    `reset(seed=s)` seeds copy `i` with `s + i` (as Gymnasium's vector envs do); a list gives
    one seed per copy.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, env_id: str, num_envs: int, **options: Any) -> None:
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool):
            raise ValueError(f"num_envs must be an integer, got {num_envs!r}")
        self._env = _deeprl.VecEnv(env_id, int(num_envs), {k: _option_text(v) for k, v in options.items()})
        self.env_id = env_id
        self.num_envs = int(num_envs)
        self.single_observation_space = _space(self._env.observation_space())
        self.single_action_space = _space(self._env.action_space())
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self.closed = False

    def _observations(self, flat: np.ndarray) -> np.ndarray:
        space = self.single_observation_space
        if isinstance(space, spaces.Discrete):
            return flat[:, 0].astype(np.int64)
        if isinstance(space, spaces.Box):
            return flat.reshape((self.num_envs,) + space.shape)
        return flat.astype(space.dtype).reshape((self.num_envs,) + space.shape)

    def reset(self, *, seed: Any = None, options: Optional[dict] = None):
        if seed is None:
            seeds = None
        elif isinstance(seed, (int, np.integer)):
            if seed < 0:
                raise ValueError(f"seed must be non-negative, got {seed}")
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if any(s is not None and s < 0 for s in seeds):
                raise ValueError(f"seeds must be non-negative, got {seed!r}")
        return self._observations(self._env.reset(seeds)), {}

    def step(self, actions: Any):
        space = self.single_action_space
        if isinstance(space, spaces.Discrete):
            array = np.asarray(actions)
            if array.shape != (self.num_envs,) or not np.issubdtype(array.dtype, np.integer):
                raise ValueError(f"{self.env_id}: expected {self.num_envs} integer actions, got shape {array.shape}"
                                 f" of {array.dtype}")
            array = np.ascontiguousarray(array, dtype=np.int64)
            out = self._env.step_discrete(array - int(space.start) if space.start else array)
        elif isinstance(space, spaces.Box):
            array = np.asarray(actions, dtype=np.float32)
            if array.shape != (self.num_envs,) + space.shape:
                raise ValueError(f"{self.env_id}: expected actions of shape {(self.num_envs,) + space.shape},"
                                 f" got {array.shape}")
            out = self._env.step_continuous(np.ascontiguousarray(array.reshape(self.num_envs, -1)))
        else:
            array = np.asarray(actions, dtype=np.int64)
            out = self._env.step_multi(np.ascontiguousarray(array.reshape(self.num_envs, -1)))
        obs, rewards, terminated, truncated = out
        return self._observations(obs), rewards, terminated, truncated, {}

    def close_extras(self, **kwargs: Any) -> None:
        self._env.close()


def make_vec(env_id: str, num_envs: int = 1, **options: Any) -> DeeprlVecEnv:
    """`num_envs` copies of the registered `env_id` as one `gymnasium.vector.VectorEnv`
    stepped in Rust (next-step autoreset); `options` as `make` takes them."""
    return DeeprlVecEnv(env_id, num_envs, **options)


def register_envs() -> None:
    """Registers every deeprl environment with Gymnasium as `deeprl/ID` (idempotent)."""
    for env_id in env_ids():
        name = f"deeprl/{env_id}"
        if name not in gym.registry:
            gym.register(id=name, entry_point="deeprl:DeeprlEnv", kwargs={"env_id": env_id}, disable_env_checker=True)


register_envs()


def _python_env_factory(env: Any) -> Optional[Callable[[], PythonEnvAdapter]]:
    """`None` for a registered deeprl id; otherwise a factory of adapters over the Python env
    that `env` names: `"gym:ID"` or an id only Gymnasium knows, a `gymnasium.Env` (deep-copied
    for each copy the learner makes) or a callable returning one."""
    if isinstance(env, str):
        if env.startswith("gym:"):
            gym_id = env[len("gym:"):]
        elif env in env_ids():
            return None
        else:
            gym_id = env
        if not env.startswith("gym:") and gym_id not in gym.registry:
            raise ValueError(f"unknown environment {env!r}: not a deeprl id and not registered with Gymnasium")
        return gym_factory(gym_id)
    if isinstance(env, gym.Env):
        PythonEnvAdapter(env)  # checks the spaces now, not inside training
        return lambda: PythonEnvAdapter(copy.deepcopy(env))
    if callable(env):
        return lambda: PythonEnvAdapter(env())
    raise ValueError(f"env must be an environment id, a gymnasium.Env or a factory, got {type(env).__name__}")


def train(
    algo: str,
    env: str,
    steps: Optional[int] = None,
    seed: int = 0,
    config: Optional[Mapping[str, Any]] = None,
    env_options: Optional[Mapping[str, Any]] = None,
    runs_dir: str = "runs",
    eval_every: int = 0,
    eval_episodes: int = 10,
    checkpoint_every: int = 0,
    use_zoo: bool = True,
    progress: bool = False,
    redis: Optional[str] = None,
    run: str = "deeprl",
    max_len: int = 8,
    init_from: Optional[str] = None,
    reinit: Sequence[str] = (),
    randomize: Optional[Mapping[str, Any]] = None,
    context: bool = False,
    stop_at: Optional[float] = None,
) -> dict:
    """Trains `algo` as `deeprl train` does (the zoo preset for the env unless
    `use_zoo=False`, then `config` over it) and returns `{"run_dir", "steps", "episodes",
    "eval_mean", "eval_std", "eval_returns"}`.

    `env` is a registered deeprl id (stepped in Rust), or a Python environment the learner
    steps through the interpreter: `"gym:ID"` (or an id only Gymnasium knows), a
    `gymnasium.Env` (deep-copied for each copy the learner makes) or a callable returning
    one. A space the algorithm cannot handle is a `ValueError`.

    `stop_at=R` ends training once an evaluation (every `eval_every` steps) reaches mean return
    `R`, so `steps` becomes a limit (`deeprl train --stop-at`).

    With `redis="redis://:PASSWORD@HOST:PORT"` this process is the learner of run `run` on that
    server (`deeprl learner`; impala, a3c, apex and r2d2): actors join with `deeprl.actor(...)`,
    `deeprl actor`, or `deeprl.distributed.launch` on a Ray cluster.

    Transfer (`deeprl train --init-from/--randomize`): `init_from=RUN_DIR` scores that run's
    policy on `env` as it is and fine-tunes from its layers that fit (the result adds
    `"zero_shot_mean"` and `"transferred"`; `reinit` names layers to keep fresh), and
    `randomize={"length": (0.25, 2.5)}` draws physical parameters anew each episode (a number
    fixes one); `context=True` appends the drawn values to the observations (a policy told its
    task, e.g. `env="Navigation2D-v0", randomize={"goal_x": (-0.5, 0.5), "goal_y": (-0.5, 0.5)}`)."""
    factory = _python_env_factory(env)
    env_name = env if factory is None else "python"
    overrides = [f"{k}={_config_text(v)}" for k, v in (config or {}).items()]
    options = {k: _option_text(v) for k, v in (env_options or {}).items()}
    ranges = [_range_text(k, v) for k, v in (randomize or {}).items()]
    return _deeprl.train(
        algo, env_name, steps, seed, overrides, options, runs_dir, eval_every, eval_episodes, checkpoint_every,
        use_zoo, progress, factory, redis, run, max_len, init_from, list(reinit), ranges, context, stop_at,
    )


def _range_text(name: str, value: Any) -> str:
    """`NAME=LOW:HIGH` from `(low, high)`, or `NAME=VALUE` from a number."""
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"randomize[{name!r}]: give (low, high) or a number, got {value!r}")
        return f"{name}={float(value[0])!r}:{float(value[1])!r}"
    return f"{name}={float(value)!r}"


def meta(family: str, method: Optional[str] = None, seed: int = 0, iterations: Optional[int] = None,
         config: Optional[Mapping[str, Any]] = None) -> dict:
    """Meta-trains as `deeprl meta FAMILY --method METHOD` does and returns
    `{"family", "method", "config", "outcome"}`: `family` is sinusoid (MAML, first_order,
    reptile, pretrained), navigation (maml, first_order, pretrained, or pearl), bandit or mdp
    (rl2); `config` overrides the method's settings (`{"goals": "square"}` for PEARL), and
    `iterations` its meta-updates (PEARL: rounds; RL²: PPO iterations). The outcome holds the
    adaptation curve: `outcome["curve"]` for MAML and its relatives, `outcome["returns"]`
    (episode 1, 2, … on a new goal) for PEARL, `outcome["curves"]` (regret) for RL²."""
    overrides = [f"{k}={_config_text(v)}" for k, v in (config or {}).items()]
    return json.loads(_deeprl.meta(family, method, seed, iterations, overrides))


def actor(redis: str, run: str = "deeprl", actor_id: int = 0, seed: int = 0,
          max_messages: Optional[int] = None, wait_s: float = 30.0) -> int:
    """Works for the learner of run `run` on the Redis server `redis` (as `deeprl actor`),
    building envs and networks from the learner's published spec, until the learner finishes
    or `max_messages` are sent; returns the number sent."""
    return _deeprl.actor(redis, run, actor_id, seed, max_messages, wait_s)


class Agent:
    """A trained agent (see `load`)."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    @property
    def algo(self) -> str:
        return self._inner.algo

    def predict(self, obs: Any, deterministic: bool = True) -> np.ndarray:
        """Actions for one observation or a batch `[N, ...]`: float32 rows (a discrete action as
        its index, cast with `.astype(int)`)."""
        array = np.asarray(obs, dtype=np.float32)
        single = array.ndim <= 1
        batch = np.ascontiguousarray(array.reshape(1, -1) if single else array.reshape(array.shape[0], -1))
        actions = self._inner.predict(batch, deterministic)
        return actions[0] if single else actions

    def evaluate(self, episodes: int = 10, seed: Optional[int] = None) -> dict:
        """Evaluates on the run's environment: `{"mean", "std", "returns", "lengths"}`."""
        return self._inner.evaluate(episodes, seed)


def _recorded_gym_env(path: str) -> Optional[str]:
    """The `gym:ID` a run directory's train.json records, if that is what it trained on."""
    try:
        with open(os.path.join(str(path), "train.json"), encoding="utf-8") as f:
            env_id = json.load(f).get("env_id", "")
    except (OSError, ValueError):
        return None  # no run directory (a checkpoint folder) or no train.json: the loader says
    return env_id if isinstance(env_id, str) and env_id.startswith("gym:") else None


def load(path: str, env: Any = None) -> Agent:
    """Loads a run directory's best checkpoint (else final, else the newest complete one) or a
    checkpoint folder. A run trained on a Gymnasium id (`gym:ID`) makes its env again; one
    trained on another Python environment needs `env` again (as `train` takes it)."""
    if env is None:
        env = _recorded_gym_env(path)
    factory = None if env is None else _python_env_factory(env)
    return Agent(_deeprl.Agent.load(str(path), factory))
