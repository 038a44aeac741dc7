"""Distributed RL from Python: a learner and actors over a real Redis server this test starts
(loopback, a free port, a password), first as plain threads through `deeprl.train(redis=...)`
and `deeprl.actor` (A3C), then as Ray tasks on a local `ray.init()` cluster with
`deeprl.distributed.launch` (Ape-X)."""

import csv
import secrets
import socket
import subprocess
import threading
import time
from pathlib import Path

import gymnasium as gym
import pytest

import deeprl

ROOT = Path(__file__).resolve().parents[3]
REDIS = ROOT / ".deps" / "redis" / "bin"


@pytest.fixture()
def redis_url():
    server = REDIS / "redis-server"
    assert server.exists(), f"{server} is missing: run `bash scripts/install-redis.sh` first"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    password = secrets.token_hex(12)
    proc = subprocess.Popen(
        [str(server), "--port", str(port), "--bind", "127.0.0.1", "--requirepass", password,
         "--save", "", "--appendonly", "no"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    cli = [str(REDIS / "redis-cli"), "-p", str(port), "--no-auth-warning", "-a", password]
    for _ in range(200):
        if subprocess.run(cli + ["PING"], capture_output=True, text=True).stdout.strip() == "PONG":
            break
        time.sleep(0.05)
    else:
        proc.kill()
        raise RuntimeError("redis-server did not start")
    yield f"redis://:{password}@127.0.0.1:{port}"
    proc.terminate()
    proc.wait(timeout=10)


def best_eval(run_dir):
    with open(Path(run_dir) / "metrics.csv") as f:
        rows = [r for r in csv.reader(f) if len(r) == 4 and r[2] == "eval/mean_return"]
    return max(float(r[3]) for r in rows)


def test_a_python_learner_learns_from_python_actors_over_redis(redis_url, tmp_path):
    sent = []
    threads = [
        threading.Thread(target=lambda i=i: sent.append(deeprl.actor(redis_url, run="py", actor_id=i, seed=i)))
        for i in range(2)
    ]
    for t in threads:
        t.start()
    # Real threads over a real server: the workers' lag varies from run to run (one CI run peaked
    # at 250.8 by 300k frames), so the budget is a generous limit and the run stops at 475.
    result = deeprl.train("a3c", env="CartPole-v1", steps=1_500_000, redis=redis_url, run="py",
                          runs_dir=str(tmp_path), eval_every=20_000, stop_at=475.0)
    for t in threads:
        t.join(timeout=60)
    assert len(sent) == 2 and all(n > 0 for n in sent)
    assert best_eval(result["run_dir"]) >= 475.0


def test_bad_broker_arguments_are_value_errors():
    with pytest.raises(ValueError, match="password"):
        deeprl.train("impala", env="CartPole-v1", steps=1000, redis="redis://learner.invalid:6379")
    with pytest.raises(ValueError, match="only impala, a3c, apex and r2d2"):
        deeprl.train("ppo", env="CartPole-v1", steps=1000, redis="redis://127.0.0.1:1")
    with pytest.raises(ValueError, match="max_len"):
        deeprl.train("impala", env="CartPole-v1", redis="redis://127.0.0.1:1", max_len=0)
    # Remote actors make the env by its registered id: a Python env cannot be shared with them.
    with pytest.raises(ValueError, match="registered environment"):
        deeprl.train("impala", env=lambda: gym.make("CartPole-v1"), steps=1000, redis="redis://127.0.0.1:1")


def test_ray_launches_the_learner_and_actors_on_a_local_cluster(redis_url, tmp_path):
    import ray  # installed for the tests by scripts/install-python.sh (an extra for users)

    import deeprl.distributed

    with pytest.raises(ValueError, match="no distributed form"):
        deeprl.distributed.launch("ppo", env="CartPole-v1", redis=redis_url)
    ray.init(num_cpus=3, include_dashboard=False, log_to_driver=False)
    try:
        with pytest.raises(ValueError, match="need 5 CPUs"):
            deeprl.distributed.launch("impala", env="CartPole-v1", redis=redis_url, actors=4)
        # Asynchronous actors: a generous limit, stopping at 475.
        result = deeprl.distributed.launch("apex", env="CartPole-v1", redis=redis_url, actors=2, run="ray",
                                           steps=750_000, eval_every=25_000, runs_dir=str(tmp_path),
                                           stop_at=475.0)
    finally:
        ray.shutdown()
    assert len(result["actor_messages"]) == 2 and all(n > 0 for n in result["actor_messages"])
    assert Path(result["run_dir"]).is_relative_to(tmp_path)
    assert best_eval(result["run_dir"]) >= 475.0
