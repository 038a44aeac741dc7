"""Distributed training on a Ray cluster: the learner and the actors of IMPALA, A3C or Ape-X
as Ray tasks, talking over the same Redis transport as `deeprl learner` / `deeprl actor`
(Ray only places the processes; experience and parameters go through Redis).

    import ray, deeprl.distributed
    ray.init()                                    # or ray.init(address="auto") on a cluster
    result = deeprl.distributed.launch("impala", env="CartPole-v1",
                                       redis="redis://:PASSWORD@HOST:6379", actors=4)

Ray is an optional dependency (`pip install deeprl[ray]`); nothing else in deeprl needs it.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Optional

from . import actor as _actor
from . import train as _train

__all__ = ["launch"]

DISTRIBUTED_ALGORITHMS = ("impala", "a3c", "apex", "r2d2")


def _ray() -> Any:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - the message is the point
        raise ImportError("deeprl.distributed needs Ray: pip install 'deeprl[ray]' (or pip install ray)") from e
    return ray


def launch(
    algo: str,
    env: str,
    redis: str,
    actors: int = 2,
    run: str = "deeprl",
    steps: Optional[int] = None,
    seed: int = 0,
    config: Optional[Mapping[str, Any]] = None,
    runs_dir: str = "runs",
    eval_every: int = 0,
    eval_episodes: int = 10,
    checkpoint_every: int = 0,
    stop_at: Optional[float] = None,
    actor_options: Optional[Mapping[str, Any]] = None,
    learner_options: Optional[Mapping[str, Any]] = None,
) -> dict:
    """Starts one learner and `actors` actors of `algo` as Ray tasks (on a running Ray, or a
    local one `ray.init()` starts), waits for the learner to finish and for the actors to stop,
    and returns the learner's result (`deeprl.train`'s dict) with `"actor_messages"`, the
    number each actor sent (`stop_at` ends the run at that evaluation return, as in `train`). `actor_options` / `learner_options` go to `.options()` of the
    tasks (`num_cpus`, `resources`, ...). The run directory is written where the learner runs."""
    if algo not in DISTRIBUTED_ALGORITHMS:
        raise ValueError(f"{algo!r} has no distributed form; choose one of {', '.join(DISTRIBUTED_ALGORITHMS)}")
    if actors < 1:
        raise ValueError(f"actors must be at least 1, got {actors}")
    ray = _ray()
    if not ray.is_initialized():
        ray.init(include_dashboard=False, log_to_driver=False)
    learner_opts = {"num_cpus": 1, **dict(learner_options or {})}
    actor_opts = {"num_cpus": 1, **dict(actor_options or {})}
    # The learner waits for its actors: all of them must be able to run at once.
    need = learner_opts["num_cpus"] + actors * actor_opts["num_cpus"]
    have = ray.cluster_resources().get("CPU", 0)
    if need > have:
        raise ValueError(
            f"the learner and {actors} actors need {need} CPUs at once, the Ray cluster has {have}: "
            "start Ray with more (ray.init(num_cpus=...)) or pass actor_options={'num_cpus': 0.5}"
        )
    # Where the learner runs, relative to the driver's folder.
    runs_dir = os.path.abspath(runs_dir)

    @ray.remote
    def learner_task() -> dict:
        return _train(algo, env, steps=steps, seed=seed, config=config, runs_dir=runs_dir,
                      eval_every=eval_every, eval_episodes=eval_episodes,
                      checkpoint_every=checkpoint_every, redis=redis, run=run, stop_at=stop_at)

    @ray.remote
    def actor_task(actor_id: int) -> int:
        return _actor(redis, run=run, actor_id=actor_id, seed=seed * 1000 + actor_id, wait_s=120.0)

    learner_ref = learner_task.options(**learner_opts).remote()
    actor_refs = [actor_task.options(**actor_opts).remote(i) for i in range(actors)]
    result = ray.get(learner_ref)
    result["actor_messages"] = ray.get(actor_refs)
    return result
