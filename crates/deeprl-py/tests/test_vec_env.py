"""`deeprl.make_vec`: a `gymnasium.vector.VectorEnv` stepped in Rust, checked against the same
number of single environments driven by hand with Gymnasium 1.x's next-step autoreset."""

import gymnasium as gym
import numpy as np
import pytest

import deeprl


def _by_hand(env_id, n, seed, actions, **options):
    """What a next-step-autoreset vector env must return, from `n` single envs."""
    envs = [deeprl.make(env_id, **options) for _ in range(n)]
    obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]
    pending = [False] * n
    out = [np.stack(obs)]
    for batch in actions:
        rows, rewards, terms, truncs = [], [], [], []
        for i, env in enumerate(envs):
            if pending[i]:
                o, r, te, tr = env.reset()[0], 0.0, False, False
            else:
                o, r, te, tr, _ = env.step(batch[i])
            pending[i] = te or tr
            rows.append(o)
            rewards.append(r)
            terms.append(te)
            truncs.append(tr)
        out.append((np.stack(rows), np.array(rewards), np.array(terms), np.array(truncs)))
    return out


@pytest.mark.parametrize(
    "env_id, options, steps",
    [("CartPole-v1", {}, 120), ("Pendulum-v1", {}, 230), ("FrozenLake-v1", {"is_slippery": True}, 80)],
)
def test_make_vec_equals_single_envs_with_next_step_autoreset(env_id, options, steps):
    n = 6
    vec = deeprl.make_vec(env_id, n, **options)
    assert isinstance(vec, gym.vector.VectorEnv) and vec.num_envs == n
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    vec.action_space.seed(1)
    actions = [vec.action_space.sample() for _ in range(steps)]
    expected = _by_hand(env_id, n, 10, actions, **options)
    obs, info = vec.reset(seed=10)
    np.testing.assert_array_equal(obs, expected[0])
    assert vec.observation_space.contains(obs) and info == {}
    ended = 0
    previous = obs
    for t, batch in enumerate(actions):
        obs, rewards, terminated, truncated, _ = vec.step(batch)
        want_obs, want_r, want_te, want_tr = expected[t + 1]
        np.testing.assert_array_equal(obs, want_obs, err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards, want_r, err_msg=f"step {t}")
        np.testing.assert_array_equal(terminated, want_te, err_msg=f"step {t}")
        np.testing.assert_array_equal(truncated, want_tr, err_msg=f"step {t}")
        assert obs is not previous and not np.shares_memory(obs, previous), "fresh arrays each step"
        previous = obs
        ended += int(np.sum(terminated | truncated))
    assert ended >= 2, f"{env_id}: the run must cross episode ends to test the autoreset"


def test_make_vec_bad_input_is_a_clear_error():
    vec = deeprl.make_vec("CartPole-v1", 4)
    with pytest.raises(ValueError, match="reset"):
        vec.step(np.zeros(4, dtype=np.int64))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="4 integer actions"):
        vec.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="integer"):
        vec.step(np.zeros(4))
    before = vec.step(np.zeros(4, dtype=np.int64))[0]
    with pytest.raises(ValueError, match="env 2.*out of range"):
        vec.step(np.array([0, 1, 5, 0]))
    with pytest.raises(ValueError, match="out of range"):
        vec.step(np.array([0, -1, 0, 0]))
    # A refused batch steps nothing: the same action sequence continues as if it never came.
    twin = deeprl.make_vec("CartPole-v1", 4)
    twin.reset(seed=0)
    twin.step(np.zeros(4, dtype=np.int64))
    np.testing.assert_array_equal(vec.step(np.ones(4, dtype=np.int64))[0], twin.step(np.ones(4, dtype=np.int64))[0])
    assert before.shape == (4, 4)
    pendulum = deeprl.make_vec("Pendulum-v1", 2)
    pendulum.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        pendulum.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="env 1.*not finite"):
        pendulum.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="num_envs"):
        deeprl.make_vec("CartPole-v1", 0)
    with pytest.raises(ValueError, match="unknown|NoSuchEnv"):
        deeprl.make_vec("NoSuchEnv-v0", 2)
    with pytest.raises(ValueError, match="3 seeds for 4"):
        vec.reset(seed=[1, 2, 3])
    vec.close()
    with pytest.raises(ValueError, match="closed"):
        vec.reset()
