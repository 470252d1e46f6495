"""PourEnv: spaces, gymnasium and TorchRL checks, seeding, bad actions, cameras, labels."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import envs
from envs.labels import PourState, fullness_bucket, measure, tilt_bucket, to_frame
from envs.scene import (
    BEAD_DRAWN_RADIUS,
    BEAD_RADIUS,
    SOURCE_CUP,
    TARGET_CUP,
    quaternion_from_axes,
)


@pytest.fixture
def env():
    e = envs.PourEnv(image_size=32, max_episode_steps=20)
    yield e
    e.close()


def test_make_registered_env_and_spaces():
    e = gymnasium.make("atnet/Pour-v0", image_size=24)
    obs, info = e.reset(seed=0)
    assert obs["pixels"].shape == (24, 24, 3) and obs["pixels"].dtype == np.uint8
    assert obs["joint_pos"].shape == (6,) and obs["joint_vel"].dtype == np.float32
    assert e.observation_space.contains(obs)
    assert set(info["labels"]) == set(envs.LABEL_NAMES)
    assert info["beads_in_target"] == 0.0
    assert info["labels"] == {
        "within_distance": 0,
        "tilt": 1,
        "beads_flowing": 0,
        "target_has_beads": 0,
        "fullness": 0,
    }
    e.close()


def test_connect_prints_nothing_and_leaves_stdout_working(capfd):
    capfd.readouterr()
    env = envs.PourEnv(image_size=16)
    env.close()
    print("still here")
    out, err = capfd.readouterr()
    assert "argv[0]" not in out and "argv[0]" not in err
    assert out == "still here\n"


def test_layout_seed_option_keeps_the_scene_and_varies_the_start_pose():
    env = envs.PourEnv(image_size=16, num_beads=2)
    try:
        obs, _ = env.reset(seed=5)
        scene = env.robot_base.copy(), env.target_xy.copy()
        start = obs["joint_pos"]
        starts = []
        for seed in (1, 2):
            obs, _ = env.reset(seed=seed, options={"layout_seed": 5})
            np.testing.assert_array_equal(env.robot_base, scene[0])
            np.testing.assert_array_equal(env.target_xy, scene[1])
            starts.append(obs["joint_pos"])
        env.reset(seed=1)
        assert not np.array_equal(env.target_xy, scene[1])
    finally:
        env.close()
    assert not np.allclose(starts[0], starts[1])
    assert not np.allclose(starts[0], start)
    # measured over 30 seeds: the settle steps move the joints by < 1e-3 rad
    jitter = envs.pour_env.START_JOINT_JITTER + 1e-3
    assert np.abs(np.array(starts) - envs.pour_env.HOME_JOINTS).max() <= jitter


def test_task_state_positions_are_from_the_target_cup_centre():
    env = envs.PourEnv(image_size=16, num_beads=2)
    try:
        for seed in (3, 4):  # two scenes: the target elsewhere, the arm at home either way
            _, info = env.reset(seed=seed)
            state = env.pour_state()
            middle = measure(state).source_middle
            np.testing.assert_allclose(info["task_state"][:2],
                                       middle[:2] - state.target_position[:2], atol=1e-6)
            assert info["task_state"][2] == pytest.approx(middle[2], abs=1e-6)
            np.testing.assert_allclose(state.target_position[:2], env.target_xy, atol=1e-3)
    finally:
        env.close()


def test_gymnasium_check_env():
    e = envs.PourEnv(image_size=16, max_episode_steps=5)
    check_env(e, skip_render_check=False)
    e.close()


def test_torchrl_gym_wrapper_check_env_specs():
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    tenv = GymWrapper(envs.PourEnv(image_size=16, max_episode_steps=5), pixels_only=False)
    check_env_specs(tenv, seed=0)
    td = tenv.rollout(3)
    assert td["next", "pixels"].shape == (3, 16, 16, 3)
    assert td["next", "joint_pos"].shape == (3, 6)
    tenv.close()


def _rollout(e, seed, actions):
    obs, _ = e.reset(seed=seed)
    frames, joints = [obs["pixels"]], [obs["joint_pos"]]
    for a in actions:
        obs, *_ = e.step(a)
        frames.append(obs["pixels"])
        joints.append(obs["joint_pos"])
    return np.stack(frames), np.stack(joints)


def test_same_seed_same_trajectory_regardless_of_history(env):
    actions = np.random.default_rng(0).uniform(-1, 1, size=(8, 6)).astype(np.float32)
    other = envs.PourEnv(image_size=32)
    _rollout(other, 5, actions[:3])  # some unrelated history first
    f1, j1 = _rollout(env, 3, actions)
    f2, j2 = _rollout(other, 3, actions)
    other.close()
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(j1, j2)
    f3, _ = _rollout(env, 4, actions[:0])
    assert not np.array_equal(f1[0], f3[0])


def test_beads_are_drawn_larger_than_they_collide_and_the_drawing_leaves_the_physics(
    monkeypatch,
):
    actions = np.random.default_rng(1).uniform(-1, 1, size=(12, 6)).astype(np.float32)

    def run() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        e = envs.PourEnv(image_size=48, num_beads=30)
        try:
            e.reset(seed=2)
            into_the_cup = e.render_camera("first_person", 64)  # looks down into the source cup
            _, joints = _rollout(e, 2, actions)
            bc, beads = e.client, e.scene.beads
            where = np.array([bc.getBasePositionAndOrientation(b)[0] for b in beads])
            return into_the_cup, joints, where, bc.getCollisionShapeData(beads[0], -1)[0][3][0]
        finally:
            e.close()

    def bead_pixels(frame: np.ndarray) -> int:
        near = [np.abs(frame.astype(int) - np.array(c[:3]) * 255).max(-1) < 60
                for c in envs.scene.BEAD_COLORS]
        return int(np.count_nonzero(np.any(near, 0)))

    big = run()
    monkeypatch.setattr("envs.scene.BEAD_DRAWN_RADIUS", BEAD_RADIUS)
    small = run()
    assert BEAD_DRAWN_RADIUS > BEAD_RADIUS
    assert big[3] == small[3] == pytest.approx(BEAD_RADIUS)  # they collide as BEAD_RADIUS
    np.testing.assert_array_equal(big[1], small[1])  # the same arm at every step
    np.testing.assert_array_equal(big[2], small[2])  # the same beads where they fell
    assert bead_pixels(big[0]) > 1.5 * bead_pixels(small[0]) > 0  # but seen larger


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_naming_value(env, bad):
    env.reset(seed=0)
    action = np.zeros(6, np.float32)
    action[2] = bad
    with pytest.raises(ValueError, match=rf"action\[2\] is {bad}"):
        env.step(action)


def test_wrong_action_shape_raises(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(5))


def test_out_of_range_actions_are_clipped(env):
    big = np.full(6, 7.5, np.float32)
    _, j_big = _rollout(env, 1, [big, -big])
    _, j_one = _rollout(env, 1, [np.ones(6, np.float32), -np.ones(6, np.float32)])
    np.testing.assert_array_equal(j_big, j_one)


def test_truncation_at_max_episode_steps():
    e = envs.PourEnv(image_size=16, max_episode_steps=3)
    e.reset(seed=0)
    flags = [e.step(np.zeros(6))[3] for _ in range(3)]
    assert flags == [False, False, True]
    e.close()


def test_knocked_over_target_terminates(env):
    env.reset(seed=0)
    bc, cup = env.client, env.scene.target_cup
    pos, _ = bc.getBasePositionAndOrientation(cup)
    lying = bc.getQuaternionFromEuler((np.pi / 2, 0.0, 0.0))
    bc.resetBasePositionAndOrientation(cup, (pos[0], pos[1], 0.08), lying)
    _, _, terminated, truncated, info = env.step(np.zeros(6))
    assert terminated and not truncated and info["target_toppled"]
    keep_going = envs.PourEnv(image_size=16, terminate_on_failure=False)
    keep_going.reset(seed=0)
    bc, cup = keep_going.client, keep_going.scene.target_cup
    bc.resetBasePositionAndOrientation(cup, (pos[0], pos[1], 0.08), lying)
    _, _, terminated, _, info = keep_going.step(np.zeros(6))
    assert not terminated and info["target_toppled"]
    keep_going.close()


def test_cameras_render_and_render_matches_obs(env):
    assert len(envs.SEEN_CAMERAS) == 12 and len(envs.UNSEEN_CAMERAS) == 6
    assert not set(envs.SEEN_CAMERAS) & set(envs.UNSEEN_CAMERAS)
    assert env.policy_camera == "third_person_0"
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), obs["pixels"])
    images = {}
    for name in env.camera_names:
        img = env.render_camera(name, size=20)
        assert img.shape == (20, 20, 3) and img.dtype == np.uint8
        assert img.std() > 5, f"camera {name} rendered a flat image"
        images[name] = img
    assert not np.array_equal(images["third_person_0"], images["unseen_0"])
    with pytest.raises(KeyError, match="unknown camera 'nope'"):
        env.render_camera("nope")


def _state(source_middle, tilt_rad, target_xy, beads, velocities=None, target_up=(0, 0, 1)):
    # Cup tilted about the world x axis: its opening leans towards -y for positive tilt.
    up = np.array([0.0, -np.sin(tilt_rad), np.cos(tilt_rad)])
    x_axis = np.array([1.0, 0.0, 0.0])
    source_floor = np.asarray(source_middle) - up * SOURCE_CUP.height / 2
    beads = np.asarray(beads, dtype=float).reshape(-1, 3)
    return PourState(
        source_position=source_floor,
        source_quaternion=quaternion_from_axes(x_axis, up),
        target_position=np.array([target_xy[0], target_xy[1], TARGET_CUP.wall]),
        target_quaternion=quaternion_from_axes(
            (1, 0, 0) if target_up[0] == 0 else (0, 0, 1), target_up
        ),
        bead_positions=beads,
        bead_velocities=np.zeros_like(beads) if velocities is None else np.asarray(velocities),
    )


def test_labels_on_constructed_states():
    in_target = [0.45, 0.0, TARGET_CUP.wall + BEAD_RADIUS]
    in_source = [0.45, 0.08, 0.2]
    # Upright source 8 cm beside the target; one bead in each cup.
    m = measure(_state((0.45, 0.08, 0.2), 0.0, (0.45, 0.0), [in_target, in_source]))
    assert m.beads_in_target == 0.5 and m.beads_in_source == 0.5
    assert m.labels == {
        "within_distance": 1,
        "tilt": 1,
        "beads_flowing": 0,
        "target_has_beads": 1,
        "fullness": 2,
    }
    # Tilted 100 degrees towards the target (it is at -y), a bead falling between the cups.
    falling = [0.45, 0.04, 0.15]
    m = measure(
        _state(
            (0.45, 0.08, 0.2), np.radians(100), (0.45, 0.0), [falling], velocities=[[0, 0, -1.0]]
        )
    )
    assert m.labels["tilt"] == 3 and m.labels["beads_flowing"] == 1
    assert m.labels["target_has_beads"] == 0 and m.labels["fullness"] == 0
    # Tilted 50 degrees away from a target 30 cm off: not within distance, tilt bucket -45.
    m = measure(_state((0.45, -0.3, 0.2), np.radians(50), (0.45, 0.0), [in_target] * 3))
    assert m.labels["within_distance"] == 0 and m.labels["tilt"] == 0
    assert m.beads_in_target == 1.0 and m.labels["fullness"] == 4
    # A bead resting on the table is not flowing; a knocked-over target is seen as such.
    m = measure(
        _state(
            (0.45, 0.08, 0.2),
            0.0,
            (0.45, 0.0),
            [[0.7, 0.3, BEAD_RADIUS]],
            velocities=[[0.3, 0, 0]],
            target_up=(0, 1, 0),
        )
    )
    assert m.labels["beads_flowing"] == 0 and m.target_upright_cos == pytest.approx(0.0, abs=1e-9)


def test_buckets():
    assert [tilt_bucket(a) for a in (-90, -22.6, -22.5, 0, 22.4, 22.5, 67.4, 67.5, 170)] == [
        0,
        0,
        1,
        1,
        1,
        2,
        2,
        3,
        3,
    ]
    assert [fullness_bucket(f) for f in (0, 0.12, 0.125, 0.37, 0.5, 0.874, 0.875, 1)] == [
        0,
        0,
        1,
        1,
        2,
        3,
        4,
        4,
    ]


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
)
def test_to_frame_inverts_the_pose(x_axis, z_axis, point):
    x, z = np.array(x_axis), np.array(z_axis)
    assume(np.linalg.norm(z) >= 0.1 and np.linalg.norm(np.cross(x, z)) >= 0.1 * np.linalg.norm(z))
    q = quaternion_from_axes(x, z)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    origin = np.array([0.1, -0.2, 0.3])
    local = to_frame(np.array([point]) + origin, origin, q)[0]
    # The frame's z axis is z normalised: the point's z coordinate is its projection on it.
    assert local[2] == pytest.approx(np.dot(point, z / np.linalg.norm(z)), abs=1e-9)
    assert np.linalg.norm(local) == pytest.approx(np.linalg.norm(point), abs=1e-9)


def test_cup_driven_out_of_the_workspace_terminates(env):
    env.reset(seed=0)
    # Swing the arm round to face backwards: the cup ends up behind the robot base.
    env.client.resetJointState(env.scene.robot, 1, np.pi)
    _, _, terminated, _, info = env.step(np.zeros(6))
    assert terminated and info["source_cup_lost"] and not info["target_toppled"]
