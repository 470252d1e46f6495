"""recipes/bench_reward.py: its two statistics on constructed cases, and a tiny end-to-end run."""

import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

import bench_reward  # noqa: E402

from atnet_rl.nets import ATNet  # noqa: E402
from atnet_rl.transforms import ATNetEmbedding, ExpertAlignmentReward  # noqa: E402


def test_auc_counts_ordered_pairs_and_half_ties():
    returns = np.array([-1.0, -2.0, -3.0, -2.0])
    success = np.array([True, True, False, False])
    # pairs (success, failure): (-1,-3) (-1,-2) (-2,-3) win, (-2,-2) ties -> (3 + 0.5) / 4
    assert bench_reward.auc(returns, success) == 0.875
    assert bench_reward.auc(returns, ~success) == 0.125
    assert np.isnan(bench_reward.auc(returns, np.zeros(4, bool)))


def test_spearman_is_rank_based_with_average_ties():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert bench_reward.spearman(x, x**3) == 1.0
    assert bench_reward.spearman(x, -np.exp(x)) == -1.0
    # ties share their mean rank: ranks of y are (0.5, 0.5, 2, 3)
    y = np.array([5.0, 5.0, 6.0, 7.0])
    expected = np.corrcoef([0, 1, 2, 3], [0.5, 0.5, 2, 3])[0, 1]
    assert abs(bench_reward.spearman(x, y) - expected) < 1e-12
    assert np.isnan(bench_reward.spearman(x, np.ones(4)))


def test_episode_rewards_score_each_step_against_the_same_expert_step():
    torch.manual_seed(0)
    embedding = ATNetEmbedding(ATNet(backbone="small", image_size=32))
    frames = np.random.default_rng(0).integers(0, 256, (6, 32, 32, 3), dtype=np.uint8)
    reward = ExpertAlignmentReward.from_frames(frames, embedding)
    # the expert's own episode: every step t >= 1 matches expert frame t
    assert np.abs(bench_reward.episode_rewards(frames, embedding, reward)).max() < 1e-4
    # one step off: step t is scored against expert frame t, not t - 1
    late = np.concatenate([frames[:1], frames[:-1]])
    with torch.no_grad():
        e = embedding.embed(torch.from_numpy(frames))
    expected = -(e[:-1] - e[1:]).norm(dim=-1).numpy()
    np.testing.assert_allclose(bench_reward.episode_rewards(late, embedding, reward), expected,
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
    groups = written["checkpoints"][str(checkpoint)]["groups"]
    assert set(groups) == set(bench_reward.GROUPS)
    assert results[str(checkpoint)]["groups"] == groups
    # every step's reward is minus a normalised distance
    assert all(row["return_mean"] <= 0 for row in groups.values())
