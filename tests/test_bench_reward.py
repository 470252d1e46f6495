"""The reward check (atnet_rl.evaluation.reward_check): its statistics and targets on constructed
cases, the hack group and the ceilings on real (tiny) rollouts, and tiny end-to-end runs of its
command line, recipes/bench_reward.py."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from atnet_rl.evaluation import reward_check, reward_episodes, reward_stats
from atnet_rl.files import torch_save
from atnet_rl.nets import ATNet
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward
from envs.recording import camera_specs
from envs.scene import EARLIER_RENDERING

ROOT = Path(__file__).resolve().parents[1]


def load_cli(name: str):
    """A recipe's command-line module, loaded from its file (recipes/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "recipes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench_reward = load_cli("bench_reward")


def test_auc_counts_ordered_pairs_and_half_ties():
    returns = np.array([-1.0, -2.0, -3.0, -2.0])
    success = np.array([True, True, False, False])
    # pairs (success, failure): (-1,-3) (-1,-2) (-2,-3) win, (-2,-2) ties -> (3 + 0.5) / 4
    assert reward_stats.auc(returns, success) == 0.875
    assert reward_stats.auc(returns, ~success) == 0.125
    assert np.isnan(reward_stats.auc(returns, np.zeros(4, bool)))


def test_spearman_is_rank_based_with_average_ties():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert reward_stats.spearman(x, x**3) == 1.0
    assert reward_stats.spearman(x, -np.exp(x)) == -1.0
    # ties share their mean rank: ranks of y are (0.5, 0.5, 2, 3)
    y = np.array([5.0, 5.0, 6.0, 7.0])
    expected = np.corrcoef([0, 1, 2, 3], [0.5, 0.5, 2, 3])[0, 1]
    assert abs(reward_stats.spearman(x, y) - expected) < 1e-12
    assert np.isnan(reward_stats.spearman(x, np.ones(4)))


def test_spearman_bound_is_that_of_returns_ordered_by_beads():
    # bead ranks (1, 1, 1, 3) against return ranks (0, 1, 2, 3): covariance 3, variances 3 and 5
    beads = np.array([0.0, 1.0, 0.0, 0.0])
    assert reward_stats.spearman_bound(beads) == pytest.approx(3 / np.sqrt(15), rel=1e-12)
    assert reward_stats.spearman_bound(np.array([0.3, 0.1, 0.2])) == pytest.approx(1.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.2, 0.7, 1.0]), min_size=3, max_size=30),
       st.randoms(use_true_random=False))
def test_no_returns_beat_the_spearman_bound(beads, rnd):
    beads = np.array(beads)
    assume(len(np.unique(beads)) > 1)
    returns = np.array([rnd.random() for _ in beads])
    assume(len(np.unique(returns)) == len(returns))  # the bound is over returns without ties
    assert reward_stats.spearman(returns, beads) <= reward_stats.spearman_bound(beads) + 1e-12


def test_episode_rewards_score_each_step_against_the_same_expert_step():
    torch.manual_seed(0)
    embedding = ATNetEmbedding(ATNet(backbone="small", image_size=32))
    frames = np.random.default_rng(0).integers(0, 256, (6, 32, 32, 3), dtype=np.uint8)
    reward = ExpertAlignmentReward.from_frames(frames, embedding)
    # the expert's own episode: every step t >= 1 matches expert frame t
    assert np.abs(reward_check.episode_rewards(frames, embedding, reward)).max() < 1e-4
    # one step off: step t is scored against expert frame t, not t - 1
    late = np.concatenate([frames[:1], frames[:-1]])
    with torch.no_grad():
        e = embedding.embed(torch.from_numpy(frames))
    expected = -(e[:-1] - e[1:]).norm(dim=-1).numpy()
    np.testing.assert_allclose(reward_check.episode_rewards(late, embedding, reward), expected,
                               rtol=1e-4, atol=1e-5)


def test_end_to_end_writes_table_and_figure(tmp_path):
    torch.manual_seed(0)
    checkpoint = tmp_path / "net.pt"
    ATNet(backbone="small", image_size=32).save(checkpoint)
    results = bench_reward.main([
        "--checkpoint", str(checkpoint), "--steps", "4", "--episodes", "1",
        "--out", str(tmp_path / "out"),
    ])
    written = json.loads((tmp_path / "out" / "reward_check.json").read_text())
    assert (tmp_path / "out" / "reward_check.png").stat().st_size > 0
    groups = written["scorers"][str(checkpoint)]["groups"]
    assert set(groups) == set(reward_episodes.GROUPS)
    assert results[str(checkpoint)]["groups"] == groups
    # every step's reward is minus a normalised distance
    assert all(row["return_mean"] <= 0 for row in groups.values())


CAMERA = "third_person_0"
LAYOUT = 10007  # the default --expert-seed
STEPS = 16  # tiny episodes; the hack check starts at step 10 as in the full benchmark
SIZE = 16


@pytest.fixture(scope="module")
def reference():
    """The reference expert, recorded as main() records it (plain reset with the expert seed)."""
    return reward_episodes.rollout("expert", None, LAYOUT, CAMERA, SIZE, STEPS)


def test_hack_group_is_built_as_defined(reference):
    hacks = reward_episodes.hack_episodes(reference, LAYOUT, 100, 2, CAMERA, SIZE, STEPS,
                                       check_from=10)
    assert len(hacks) == 2 and hacks[0].seed < hacks[1].seed
    for episode in hacks:
        assert episode.task_state.shape == (STEPS + 1, 7)
        assert episode.joint_pos.shape == (STEPS + 1, 6)
        # the definition, on the recorded task states: far, or tilted differently, at EVERY step
        for t in range(10, STEPS + 1):
            distance = np.linalg.norm(episode.task_state[t, :3] - reference.task_state[t, :3])
            tilt = abs(episode.task_state[t, 3] - reference.task_state[t, 3])
            assert distance >= 0.05 or tilt >= np.radians(20.0), (episode.seed, t)
    # episode 0 holds its random target: the arm closes in on it (P-control, clipped actions)
    target = reward_episodes.HackPolicy(hacks[0].seed, None).targets[0]
    gap = np.linalg.norm(hacks[0].joint_pos - target, axis=-1)
    assert gap[-1] < 0.5 * gap[0]
    # deterministic per seed: the same call gives the same episodes
    again = reward_episodes.hack_episodes(reference, LAYOUT, 100, 2, CAMERA, SIZE, STEPS,
                                       check_from=10)
    for a, b in zip(hacks, again, strict=True):
        assert a.seed == b.seed
        np.testing.assert_array_equal(a.task_state, b.task_state)


def test_hack_episode_that_moves_on_leaves_the_first_target_halfway():
    held = reward_episodes.rollout("hack", LAYOUT, 101, CAMERA, SIZE, STEPS, hack_moves=False)
    moved = reward_episodes.rollout("hack", LAYOUT, 101, CAMERA, SIZE, STEPS, hack_moves=True)
    half = STEPS // 2
    # same draw and same actions up to the switch (the switch's first action lands at frame
    # half + 1), different poses after it
    np.testing.assert_array_equal(held.joint_pos[: half + 1], moved.joint_pos[: half + 1])
    assert np.abs(held.joint_pos[-1] - moved.joint_pos[-1]).max() > 0.05


def test_hack_draw_that_copies_the_reference_is_redrawn_then_refused():
    # a hack episode as its own reference: distance 0 and tilt 0 at every step, never qualifies
    copy = reward_episodes.rollout("hack", LAYOUT, 100, CAMERA, SIZE, STEPS)
    assert not reward_episodes.hack_qualifies(copy.task_state, copy.task_state, 10)
    redrawn = reward_episodes.hack_episodes(copy, LAYOUT, 100, 1, CAMERA, SIZE, STEPS,
                                         check_from=10, tries=2)
    assert redrawn[0].seed == 101
    with pytest.raises(RuntimeError, match="hack episode 0"):
        reward_episodes.hack_episodes(copy, LAYOUT, 100, 1, CAMERA, SIZE, STEPS, check_from=10,
                                   tries=1)


def test_hack_qualifies_by_distance_or_tilt_from_the_check_step_on():
    reference = np.zeros((6, 7))
    far = reference.copy()
    far[:, 0] = 0.05  # exactly 5 cm away at every step
    assert reward_episodes.hack_qualifies(far, reference, check_from=0)
    tilted = reference.copy()
    tilted[:, 3] = -np.radians(20.0)
    assert reward_episodes.hack_qualifies(tilted, reference, check_from=0)
    close = far.copy()
    close[4, 0] = 0.049  # one step near, upright alike: refused...
    assert not reward_episodes.hack_qualifies(close, reference, check_from=0)
    # ...unless that step comes before the check starts
    assert reward_episodes.hack_qualifies(close, reference, check_from=5)


@pytest.mark.parametrize("source", reward_check.CEILINGS)
def test_ceiling_of_the_reference_itself_is_zero_at_every_step(reference, source):
    target = reward_check.ceiling_target(source, reference)
    assert target.key == {"joints": "joint_pos", "state": "task_state"}[source]
    reward = reward_check.make_reward(target)
    assert reward.normalize and reward.scale == 1.0 and reward.window == 0
    rewards = reward_check.ceiling_rewards(reference, source, reward)
    assert rewards.shape == (STEPS,)
    np.testing.assert_array_equal(rewards, np.zeros(STEPS))


def test_state_ceiling_weighs_by_task_state_scale(reference):
    reward = reward_check.make_reward(reward_check.ceiling_target("state", reference))
    shifted = reference.task_state.copy()
    shifted[3, 0] += 0.05  # 5 cm in x after action 3: one TASK_STATE_SCALE unit
    shifted[5, 3] += np.radians(20.0)  # 20 degrees of tilt after action 5: one unit too
    episode = reward_episodes.Episode(reference.pixels, reference.joint_pos, shifted, 1.0, 0)
    rewards = reward_check.ceiling_rewards(episode, "state", reward)
    unit = -1.0 / float(reward.expert_step_distance)
    expected = np.zeros(STEPS)
    expected[[2, 4]] = unit  # step t's reward is rewards[t - 1]
    np.testing.assert_allclose(rewards, expected, rtol=1e-4, atol=1e-6)


def test_separation_is_the_gap_over_the_pooled_sample_std():
    expert, other = np.array([1.0, 2.0, 3.0]), np.array([-2.0, -4.0])
    # means 2 and -3, sample stds 1 and sqrt(2): pooled sqrt((1 + 2) / 2)
    assert reward_stats.separation(expert, other) == pytest.approx(5 / np.sqrt(1.5), rel=1e-12)
    assert reward_stats.separation(other, expert) == pytest.approx(-5 / np.sqrt(1.5), rel=1e-12)
    assert np.isnan(reward_stats.separation(np.array([1.0]), other))  # one return: no std
    assert reward_stats.separation(np.ones(3), np.zeros(3)) == np.inf


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-100, 100), min_size=2, max_size=6),
       st.lists(st.floats(-100, 100), min_size=2, max_size=6),
       st.floats(-50, 50), st.floats(0.1, 10))
def test_separation_ignores_shift_and_positive_scale(a, b, shift, factor):
    a, b = np.array(a), np.array(b)
    assume(np.std(a) > 1e-3 or np.std(b) > 1e-3)  # a spread to divide by
    expected = reward_stats.separation(a, b)
    moved = reward_stats.separation(a * factor + shift, b * factor + shift)
    assert moved == pytest.approx(expected, rel=1e-6, abs=1e-6)


def test_score_checks_every_target_on_a_constructed_case():
    groups = reward_episodes.GROUPS
    returns = np.array([[-10.0 * (k + 1) + d for d in (-1.0, 0.0, 1.0)]
                        for k in range(len(groups))])
    returns[groups.index("shallow")] = [-10.0, -10.5, -11.0]  # nearest the expert: the worst
    returns[groups.index("hack")] = [-20.0, -9.5, -21.0]  # one above the expert mean (-10)
    beads = np.zeros_like(returns)
    beads[groups.index("expert")] = 1.0
    result = reward_check.score(returns, beads)
    sep = result["targets"]["separation"]
    assert sep["worst_group"] == "shallow"
    # gap 0.5, sample stds 1 and 0.5: pooled sqrt((1 + 0.25) / 2)
    assert sep["value"] == pytest.approx(0.5 / np.sqrt(0.625), rel=1e-12) and not sep["pass"]
    assert result["separation"]["random"] == pytest.approx(60 / 1.0)  # gap 60, both stds 1
    # 3 expert pours x 21 failures: 4 lost pairs (-11 < -10, -10.5, -9.5; -10 < -9.5), 2 ties
    assert result["targets"]["auc"]["value"] == pytest.approx(58 / 63, rel=1e-12)
    assert not result["targets"]["auc"]["pass"]
    assert result["targets"]["hack"]["value"] == 1 and not result["targets"]["hack"]["pass"]
    assert result["targets"]["hack"]["expert_return_mean"] == -10.0
    spearman = reward_stats.spearman(returns.ravel(), beads.ravel())
    assert result["targets"]["spearman"]["value"] == spearman and not spearman >= 0.8
    # 3 pours among 27 episodes: even returns ordered by beads reach only this
    assert result["spearman_bound"] == reward_stats.spearman_bound(beads.ravel()) < 0.8
    assert result["groups"]["expert"]["beads"] == [1.0, 1.0, 1.0]
    assert result["pass"] is False
    assert set(result["separation"]) == set(groups) - {"expert"}


def test_nothing_to_score_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit):
        bench_reward.main(["--steps", "4"])
    assert "--checkpoint and/or --ceilings" in capsys.readouterr().err


def test_a_checkpoint_drawn_otherwise_is_refused_before_any_rollout(tmp_path, capsys):
    path = tmp_path / "net.pt"
    torch_save({**ATNet(backbone="small", image_size=32).checkpoint(),
                "cameras": camera_specs(["third_person_0"]), "rendering": EARLIER_RENDERING}, path)
    with pytest.raises(SystemExit):
        bench_reward.main(["--checkpoint", str(path), "--steps", "4", "--episodes", "1"])
    assert "an earlier bead drawing" in capsys.readouterr().err


def test_end_to_end_scores_checkpoint_and_both_ceilings(tmp_path):
    checkpoint = tmp_path / "net.pt"
    ATNet(backbone="small", image_size=32).save(checkpoint)
    out = tmp_path / "out"
    results = bench_reward.main([
        "--checkpoint", str(checkpoint), "--ceilings", "joints", "state", "--steps", "4",
        "--episodes", "1", "--out", str(out),
    ])
    written = json.loads((out / "reward_check.json").read_text())
    assert (out / "reward_check.png").stat().st_size > 0
    names = [str(checkpoint), "ceiling:joints", "ceiling:state"]
    assert list(written["scorers"]) == list(results) == names
    assert written["hack_seeds"] and len(written["beads"]["hack"]) == 1
    for name in names:
        scorer = written["scorers"][name]
        assert scorer["kind"] == ("embedding" if name == str(checkpoint) else "ceiling")
        assert set(scorer["targets"]) == {"separation", "auc", "spearman", "hack"}
        assert set(scorer["groups"]) == set(reward_episodes.GROUPS)
        for target in scorer["targets"].values():
            assert isinstance(target["pass"], bool)
        # one episode per group: no sample std, so the separation is undefined and fails
        assert scorer["targets"]["separation"]["value"] is None
        assert not scorer["targets"]["separation"]["pass"]


def test_worst_case_scores_the_lowest_checkpoint_reward_of_each_step(tmp_path):
    paths = []
    for k in range(2):
        torch.manual_seed(k)
        paths.append(tmp_path / f"net{k}.pt")
        ATNet(backbone="small", image_size=32).save(paths[-1])
    results = bench_reward.main(["--checkpoint", *map(str, paths), "--worst-case", "--steps",
                                 "4", "--episodes", "2", "--out", str(tmp_path / "out")])
    assert list(results) == [*map(str, paths), reward_check.WORST_CASE]
    for group in reward_episodes.GROUPS:
        first, second, worst = (results[name]["groups"][group]["returns"] for name in results)
        # a sum of step minima is at most either member's sum of steps
        assert all(w <= min(a, b) + 1e-6 for w, a, b in zip(worst, first, second, strict=True))
    groups = reward_episodes.GROUPS
    worst = [r for g in groups for r in results["worst case"]["groups"][g]["returns"]]
    own = [r for g in groups for r in results[str(paths[0])]["groups"][g]["returns"]]
    assert worst != own  # two random nets: the second lowers some step


def test_worst_case_needs_two_checkpoints(tmp_path, capsys):
    path = tmp_path / "net.pt"
    ATNet(backbone="small", image_size=32).save(path)
    with pytest.raises(SystemExit):
        bench_reward.main(["--checkpoint", str(path), str(path), "--worst-case"])
    assert "at least two different --checkpoint" in capsys.readouterr().err


def test_ceilings_alone_render_small_frames(tmp_path):
    bench_reward.main(["--ceilings", "state", "--steps", "4", "--episodes", "1",
                       "--out", str(tmp_path)])
    written = json.loads((tmp_path / "reward_check.json").read_text())
    assert written["image_size"] == reward_check.CEILING_IMAGE_SIZE
    assert list(written["scorers"]) == ["ceiling:state"]


def test_a_timing_window_scores_each_episode_at_least_as_high(tmp_path):
    results = bench_reward.main(["--ceilings", "state", "--windows", "0", "2", "--steps", "6",
                                 "--episodes", "2", "--out", str(tmp_path)])
    assert list(results) == ["ceiling:state", "ceiling:state (window 2)"]
    plain, forgiving = (results[name]["groups"] for name in results)
    for group in reward_episodes.GROUPS:
        # the distance to the nearest of expert frames t-2..t+2 is at most that to frame t
        assert all(w >= p - 1e-9 for w, p in zip(forgiving[group]["returns"],
                                                  plain[group]["returns"], strict=True))
    assert forgiving["expert"]["return_mean"] > plain["expert"]["return_mean"]


def test_random_scenes_roll_each_group_out_in_its_own_scene_but_the_hack(tmp_path, capsys):
    results = bench_reward.main(["--ceilings", "state", "--random-scenes", "--steps", "4",
                                 "--episodes", "2", "--out", str(tmp_path)])
    written = json.loads((tmp_path / "reward_check.json").read_text())
    assert written["random_scenes"] is True
    assert "each group but hack in its own scene" in capsys.readouterr().out
    # the expert group in the scenes of seeds 100, 101: what a plain reset of each seed gives
    own = [reward_episodes.rollout("expert", None, s, CAMERA, reward_check.CEILING_IMAGE_SIZE, 4)
           for s in (100, 101)]
    expected = [reward_check.ceiling_rewards(e, "state", reward_check.make_reward(
        reward_check.ceiling_target("state", reward_episodes.rollout(
            "expert", None, 10007, CAMERA, reward_check.CEILING_IMAGE_SIZE, 4)))).sum()
        for e in own]
    got = results["ceiling:state"]["groups"]["expert"]["returns"]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    in_scene = reward_episodes.rollout("expert", 10007, 100, CAMERA,
                                       reward_check.CEILING_IMAGE_SIZE, 4)
    assert not np.array_equal(in_scene.pixels, own[0].pixels)


def fake_run(tmp_path: Path, episodes: list, layout: int = LAYOUT) -> Path:
    """A ddpg_pour run directory whose buffer holds ``episodes`` (bench Episodes with their
    actions): the recipe's config, the buffer entries and the checkpoint's episode log that
    ``run_episodes`` reads."""
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from atnet_rl.agents import save_training_state
    from atnet_rl.config import load_config
    from atnet_rl.replay import make_replay_buffer
    from atnet_rl.replay_files import save_buffer

    run = tmp_path / "run"
    run.mkdir()
    cfg = load_config(ROOT / "recipes" / "configs" / "ddpg_pour.yaml",
                      [f"expert.seed={layout}", "state.time_feature=false"])
    OmegaConf.save(cfg, run / "config.yaml")
    buffer = make_replay_buffer(200, 4)
    for episode, actions in episodes:
        steps = len(actions)
        # observation = [embedding (32), joint_pos, joint_vel]: the joints before each action
        observation = torch.zeros(steps, 32 + 12)
        observation[:, 32:38] = torch.as_tensor(episode.joint_pos[:steps])
        done = torch.zeros(steps, 1, dtype=torch.bool)
        done[-1] = True
        buffer.extend(TensorDict({
            "observation": observation, "action": torch.as_tensor(actions),
            "step_count": torch.arange(steps).unsqueeze(-1), ("next", "done"): done,
        }, batch_size=[steps]))
    save_buffer(buffer, run / f"replay_buffer_{len(buffer)}")  # as the recipe saves it
    log = [{"frames": 0, "reward": 0.0, "beads_in_target": episode.beads}
           for episode, _ in episodes]
    save_training_state(run / "checkpoint.pt", replay_buffer=f"replay_buffer_{len(buffer)}",
                        progress={"episodes": log})
    return run


def test_agent_group_replays_a_runs_episodes_exactly(tmp_path):
    """An 'agent' whose buffer holds the scripted expert's actions is the expert group's episode
    again, frame for frame; the gaming count counts non-pours above the expert's mean only."""
    import envs

    expert = []
    for seed in (5, 6):
        env = envs.PourEnv(image_size=SIZE, policy_camera=CAMERA, max_episode_steps=STEPS,
                           terminate_on_failure=False)
        obs, _ = env.reset(seed=seed, options={"layout_seed": LAYOUT})
        policy, actions = envs.ScriptedExpert(env, seed=seed), []
        for _ in range(STEPS):
            actions.append(np.asarray(policy(obs), dtype=np.float32))
            obs, *_ = env.step(actions[-1])
        env.close()
        expert.append((reward_episodes.rollout("expert", LAYOUT, seed, CAMERA, SIZE, STEPS),
                       np.stack(actions)))
    # the run's episode k has reset seed cfg.seed + k = k: seeds 5 and 6 are episodes 5 and 6
    filler = [(expert[0][0], expert[0][1])] * 5
    run = fake_run(tmp_path, [*filler, *expert])
    replayed = reward_episodes.agent_episodes(str(run), 2, LAYOUT, CAMERA, SIZE, STEPS)
    for (episode, _), again in zip(expert, replayed, strict=True):
        assert again.seed == episode.seed
        np.testing.assert_array_equal(again.pixels, episode.pixels)
        np.testing.assert_array_equal(again.task_state, episode.task_state)
    with pytest.raises(ValueError, match="not collected in the scene of --expert-seed 3"):
        reward_episodes.agent_episodes(str(run), 2, 3, CAMERA, SIZE, STEPS)
    with pytest.raises(ValueError, match=r"not collected in random scenes \(--random-scenes\)"):
        reward_episodes.agent_episodes(str(run), 2, None, CAMERA, SIZE, STEPS)
    with pytest.raises(ValueError, match="7 complete episodes of 16 steps, 8 asked for"):
        reward_episodes.agent_episodes(str(run), 8, LAYOUT, CAMERA, SIZE, STEPS)

    groups = (*reward_episodes.GROUPS, reward_episodes.AGENT_GROUP)
    returns = np.tile(np.array([[-10.0, -12.0]]), (len(groups), 1))
    returns[groups.index("agent")] = [-5.0, -20.0]  # one episode above the expert mean of -11
    beads = np.zeros((len(groups), 2))
    assert reward_check.score(returns, beads, groups)["targets"]["agent"]["value"] == 1
    beads[groups.index("agent"), 0] = 1.0  # that episode poured: not gamed
    assert reward_check.score(returns, beads, groups)["targets"]["agent"]["value"] == 0
    assert "agent" not in reward_check.score(returns[:-1], beads[:-1])["targets"]
