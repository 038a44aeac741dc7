"""What the Rust learners call to step a Python `gymnasium.Env`. It imports only numpy and
Gymnasium, so the `deeprl` binary built with the `python` feature loads it into its embedded
interpreter as it is (`deeprl train ppo --env gym:LunarLander-v3`), and `import deeprl` uses the
same file."""

from __future__ import annotations

import difflib
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def space_dict(space: spaces.Space, what: str) -> dict:
    """A Gymnasium space as the dict the Rust side reads (Box, Discrete from 0, MultiDiscrete,
    MultiBinary); any other space is a ValueError naming it."""
    if isinstance(space, spaces.Box):
        low = np.broadcast_to(space.low, space.shape).astype(np.float32).ravel()
        high = np.broadcast_to(space.high, space.shape).astype(np.float32).ravel()
        return {"kind": "box", "low": low.tolist(), "high": high.tolist(), "shape": list(space.shape)}
    if isinstance(space, spaces.Discrete):
        return {"kind": "discrete", "n": int(space.n)}
    if isinstance(space, spaces.MultiDiscrete) and np.all(space.start == 0):
        return {"kind": "multi_discrete", "nvec": [int(n) for n in np.ravel(space.nvec)]}
    if isinstance(space, spaces.MultiBinary):
        return {"kind": "multi_binary", "n": int(np.prod(space.shape))}
    raise ValueError(f"{what} space {space} is not supported (Box, Discrete, MultiDiscrete, MultiBinary)")


class PythonEnvAdapter:
    """`reset(seed)` and `step(action)` return flat float32 observations; actions are
    converted back to the env's space (a Discrete action offset by its `start`)."""

    def __init__(self, env: Any, id: Optional[str] = None) -> None:
        if not isinstance(env, gym.Env):
            raise ValueError(f"expected a gymnasium.Env, got {type(env).__name__}")
        self.env = env
        self.obs_space = env.observation_space
        self.act_space = env.action_space
        self.observation_space_dict = space_dict(self.obs_space, "observation")
        self.action_space_dict = space_dict(self.act_space, "action")
        spec = env.spec
        # A Gymnasium id is recorded as `gym:ID`, so a run says where its env came from and
        # `deeprl eval RUN` (or `deeprl.load(RUN)`) can make it again.
        self.id = id or (spec.id if spec is not None else type(env.unwrapped).__name__)
        self.max_episode_steps = spec.max_episode_steps if spec is not None else None
        self.reward_threshold = spec.reward_threshold if spec is not None else None

    def _flat(self, obs: Any) -> np.ndarray:
        if isinstance(self.obs_space, spaces.Discrete):
            return np.array([obs - self.obs_space.start], dtype=np.float32)
        return np.ascontiguousarray(np.asarray(obs, dtype=np.float32).ravel())

    def reset(self, seed: Optional[int]) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        return self._flat(obs)

    def step(self, action: Any):
        space = self.act_space
        if isinstance(space, spaces.Discrete):
            action = int(action) + int(space.start)
        else:
            action = np.asarray(action, dtype=space.dtype).reshape(space.shape)
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return self._flat(obs), float(reward), bool(terminated), bool(truncated)


class EpisodicLife(gym.Wrapper):
    """A lost life ends the learner's episode (`terminated`) while the game goes on: the next
    unseeded reset continues it, and only a game over (or a seeded reset) restarts the
    emulator. Games that wait for FIRE get it after every start and every lost life."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.lives = 0
        self.game_over = True
        self.fire = env.unwrapped.get_action_meanings()[1:2] == ["FIRE"]

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.game_over = terminated or truncated
        lives = self.env.unwrapped.ale.lives()
        if 0 < lives < self.lives:
            terminated = True
        self.lives = lives
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        if self.game_over or seed is not None:
            obs, info = self.env.reset(seed=seed, options=options)
        else:
            obs, _, terminated, truncated, info = self.env.step(0)
            if terminated or truncated:
                obs, info = self.env.reset(options=options)
        if self.fire:
            obs, _, terminated, truncated, info = self.env.step(1)
            if terminated or truncated:
                obs, info = self.env.reset(options=options)
        self.game_over = False
        self.lives = self.env.unwrapped.ale.lives()
        return obs, info


def atari(gym_id: str) -> gym.Env:
    """An ALE game as the DQN papers feed it (Mnih et al. 2015, Machado et al. 2018): 30 no-op
    starts, 4 frames per action max-pooled over the last two, grey 84×84, a lost life ends the
    episode, rewards clipped to their sign, the last 4 frames stacked ([4, 84, 84], 0-255)."""
    try:
        import ale_py
    except ImportError as e:
        raise ImportError(f"gym:{gym_id} needs the Atari emulator: pip install ale-py opencv-python-headless") from e
    gym.register_envs(ale_py)
    if gym_id not in gym.registry:
        raise ValueError(f"unknown environment gym:{gym_id}: ale-py has no such game")
    env = gym.make(gym_id, frameskip=1)  # the preprocessing skips and max-pools itself
    env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True)
    env = EpisodicLife(env)
    env = gym.wrappers.TransformReward(env, lambda r: float(np.sign(r)))
    return gym.wrappers.FrameStackObservation(env, 4)


def is_atari(gym_id: str) -> bool:
    return gym_id.startswith("ALE/")


def gym_factory(gym_id: str) -> Callable[[], PythonEnvAdapter]:
    """A factory of adapters over `gymnasium.make(gym_id)` (an `ALE/` game with the Atari
    preprocessing of `atari`); an id Gymnasium does not know is a ValueError (after importing the
    module a `module:Env-v0` id names, as `gymnasium.make` does)."""
    if is_atari(gym_id):
        # A missing emulator or game fails in the first copy the caller makes (before training).
        return lambda: PythonEnvAdapter(atari(gym_id), id=f"gym:{gym_id}")
    name = gym_id
    if ":" in gym_id:
        module, _, gym_id = gym_id.partition(":")
        __import__(module)
    if gym_id not in gym.registry:
        close = difflib.get_close_matches(gym_id, list(gym.registry), n=3)
        hint = f"; close: {', '.join(close)}" if close else ""
        raise ValueError(f"unknown environment gym:{gym_id}: Gymnasium has no such id{hint}")
    return lambda: PythonEnvAdapter(gym.make(gym_id), id=f"gym:{name}")
