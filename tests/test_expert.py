"""ScriptedExpert: pours through the env's own step, deterministically; failure kinds fail."""

import numpy as np
import pytest

import envs


def _episode(env, seed, failure=None, expert_seed=None):
    expert = envs.ScriptedExpert(
        env, failure=failure, seed=seed if expert_seed is None else expert_seed
    )
    obs, info = env.reset(seed=seed)
    actions, toppled = [], False
    while True:
        a = expert(obs)
        actions.append(a)
        obs, _, terminated, truncated, info = env.step(a)
        toppled = toppled or info["target_toppled"]
        if terminated or truncated:
            return info["beads_in_target"], toppled, np.stack(actions)


@pytest.fixture(scope="module")
def env():
    e = envs.PourEnv(image_size=16)
    yield e
    e.close()


@pytest.mark.parametrize("seed", [0, 7])
def test_expert_fills_target(env, seed):
    fraction, toppled, actions = _episode(env, seed)
    assert fraction >= 0.9 and not toppled
    assert actions.dtype == np.float32 and actions.shape == (env.max_episode_steps, 6)
    assert np.abs(actions).max() <= 1.0


@pytest.mark.parametrize("failure", ["miss", "topple"])
def test_failure_kinds_fail(env, failure):
    fraction, toppled, _ = _episode(env, 3, failure)
    assert fraction < 0.2 or toppled
    if failure == "topple":
        assert toppled


def test_expert_is_deterministic_and_jitters_per_seed(env):
    f1, _, a1 = _episode(env, 2, expert_seed=11)
    f2, _, a2 = _episode(env, 2, expert_seed=11)
    np.testing.assert_array_equal(a1, a2)
    assert f1 == f2
    _, _, a3 = _episode(env, 2, expert_seed=12)
    assert not np.array_equal(a1, a3)


def test_expert_reads_without_moving_the_robot(env):
    obs, _ = env.reset(seed=1)
    expert = envs.ScriptedExpert(env, seed=0)
    before = env.joint_state()
    for _ in range(3):
        expert(obs)
    after = env.joint_state()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_bad_arguments(env):
    with pytest.raises(ValueError, match="failure must be None or one of"):
        envs.ScriptedExpert(env, failure="spill")
    with pytest.raises(TypeError, match="needs a PourEnv"):
        envs.ScriptedExpert(object())


def test_expert_joining_midway_plans_from_there(env):
    obs, _ = env.reset(seed=5)
    for _ in range(4):
        obs, *_ = env.step(np.zeros(6, np.float32))
    expert = envs.ScriptedExpert(env, seed=5)
    fraction = 0.0
    for _ in range(env.max_episode_steps - 4):
        obs, _, terminated, truncated, info = env.step(expert(obs))
        fraction = info["beads_in_target"]
        if terminated or truncated:
            break
    assert fraction >= 0.9
