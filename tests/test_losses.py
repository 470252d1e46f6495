import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from atnet_rl.losses import npairs_loss, single_view_tcn_loss, triplet_semihard_loss

FAST = settings(max_examples=30, deadline=None)


def unit(degrees: float, scale: float = 1.0) -> list[float]:
    angle = math.radians(degrees)
    return [scale * math.cos(angle), scale * math.sin(angle)]


def chord_sq(degrees: float) -> float:
    """Squared distance between two unit vectors ``degrees`` apart."""
    return 2 - 2 * math.cos(math.radians(degrees))


def brute_semihard(x: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor,
                   margin: float) -> float:
    """Loop version of the TF rule, for cross-checking."""
    x = torch.nn.functional.normalize(x.double(), dim=1)
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    losses = []
    for i in range(len(x)):
        negs = [d[i, k].item() for k in range(len(x)) if negative[i, k]]
        if not negs:
            continue
        for j in range(len(x)):
            if positive[i, j]:
                farther = [v for v in negs if v > d[i, j].item()]
                d_an = min(farther) if farther else max(negs)
                losses.append(max(d[i, j].item() - d_an + margin, 0.0))
    return sum(losses) / len(losses)


# ---------------------------------------------------------------- N-pairs

def test_npairs_hand_computed_unique_labels():
    # S = A Pᵀ = [[2, 0], [0, 1]]: row 0 -> log(1 + e^-2), row 1 -> log(1 + e^-1).
    # Regulariser: mean |a|² = 1, mean |p|² = (4 + 1) / 2 = 2.5 -> 0.002 / 4 * 3.5 = 0.00175.
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    p = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    expected = (math.log(1 + math.exp(-2)) + math.log(1 + math.exp(-1))) / 2 + 0.00175
    assert npairs_loss(a, p).item() == pytest.approx(expected, rel=1e-6)
    assert npairs_loss(a, p, torch.tensor([7, 3])).item() == pytest.approx(expected, rel=1e-6)


def test_npairs_hand_computed_repeated_labels():
    # A = I, P = diag(1, 2, 3): S = diag(1, 2, 3); labels [0, 0, 1] give targets
    # [.5, .5, 0], [.5, .5, 0], [0, 0, 1].
    # row 0: logits [1, 0, 0] -> log(e + 2) - 0.5;  row 1: [0, 2, 0] -> log(e² + 2) - 1;
    # row 2: [0, 0, 3] -> log(e³ + 2) - 3.  Regulariser 0.0005 * (1 + 14/3).
    a = torch.eye(3, dtype=torch.float64)
    p = torch.diag(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    rows = [math.log(math.e + 2) - 0.5, math.log(math.e**2 + 2) - 1, math.log(math.e**3 + 2) - 3]
    expected = sum(rows) / 3 + 0.0005 * (1 + 14 / 3)
    loss = npairs_loss(a, p, torch.tensor([0, 0, 1]))
    assert loss.item() == pytest.approx(expected, rel=1e-12)


@FAST
@given(st.integers(1, 6), st.integers(1, 5), st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_npairs_regulariser_is_exact(n, d, reg, seed):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(n, d, generator=g, dtype=torch.float64)
    p = torch.randn(n, d, generator=g, dtype=torch.float64)
    labels = torch.randint(0, 3, (n,), generator=g)
    difference = npairs_loss(a, p, labels, reg) - npairs_loss(a, p, labels, 0.0)
    expected = reg / 4 * ((a**2).sum(1).mean() + (p**2).sum(1).mean())
    assert difference.item() == pytest.approx(expected.item(), rel=1e-9, abs=1e-12)
    # Unique labels are the identity target.
    unique = npairs_loss(a, p, torch.arange(n), reg)
    assert unique.item() == pytest.approx(npairs_loss(a, p, None, reg).item(), rel=1e-12)


def test_npairs_has_gradients_and_decreases_with_alignment():
    a = torch.randn(8, 4, requires_grad=True)
    npairs_loss(a, a.detach() + 0.1).backward()
    assert a.grad is not None and torch.isfinite(a.grad).all()
    x = torch.eye(8) * 5
    assert npairs_loss(x, x, reg_lambda=0) < npairs_loss(x, x.roll(1, 0), reg_lambda=0)


@pytest.mark.parametrize("anchor, positive, labels, match", [
    (torch.randn(4, 3), torch.randn(5, 3), None, r"same shape.*\(4, 3\).*\(5, 3\)"),
    (torch.randn(4), torch.randn(4), None, r"anchor.*2-D.*\(4,\)"),
    (torch.randn(0, 3), torch.randn(0, 3), None, r"anchor.*non-empty"),
    (torch.randn(4, 3), torch.randn(4, 3), torch.zeros(3, dtype=torch.long), r"labels.*\[4\].*3"),
    (torch.randn(4, 3), torch.randn(4, 3), torch.zeros(4), r"labels.*integer.*float32"),
    (torch.zeros(4, 3, dtype=torch.long), torch.randn(4, 3), None, r"anchor.*floating"),
])
def test_npairs_bad_input(anchor, positive, labels, match):
    with pytest.raises(ValueError, match=match):
        npairs_loss(anchor, positive, labels)


# ---------------------------------------------------------------- semi-hard triplets

def test_triplet_picks_the_closest_negative_farther_than_the_positive():
    # Unit circle, scaled rows to check the normalisation. Anchor 0° and positive 40° (label 0);
    # negatives 20° (hard: closer than the positive), 45° (semi-hard), 120°, all other labels.
    x = torch.tensor([unit(0, 3.0), unit(40, 0.5), unit(20, 2.0), unit(45), unit(120, 7.0)],
                     dtype=torch.float64)
    labels = torch.tensor([0, 0, 1, 2, 3])
    # (anchor 0°, pos 40°): farther negatives 45° and 120°; the closest is 45°.
    # (anchor 40°, pos 0°): d_ap = chord(40); negatives at 20°, 5°, 80°: only 80° is farther.
    first = max(chord_sq(40) - chord_sq(45) + 0.2, 0.0)
    second = max(chord_sq(40) - chord_sq(80) + 0.2, 0.0)
    assert first > 0 and second == 0
    loss = triplet_semihard_loss(x, labels)
    assert loss.item() == pytest.approx((first + second) / 2, rel=1e-12)


def test_triplet_falls_back_to_the_farthest_negative():
    # Anchor 0°, positive 90° (d_ap = 2); negatives at 10° and 30° are both closer to either.
    x = torch.tensor([unit(0), unit(90), unit(10), unit(30)], dtype=torch.float64)
    labels = torch.tensor([5, 5, 1, 2])
    # anchor 0°: negatives 10° and 30° away, farthest 30°; anchor 90°: negatives 80° and 60°
    # away, farthest 80° (the hardest, 60°, would give a different number).
    expected = ((2 - chord_sq(30) + 0.2) + (2 - chord_sq(80) + 0.2)) / 2
    assert triplet_semihard_loss(x, labels).item() == pytest.approx(expected, rel=1e-12)


@FAST
@given(st.integers(3, 12), st.integers(1, 4), st.integers(2, 4), st.integers(0, 2**31 - 1))
def test_triplet_matches_the_loop_reference(n, d, num_labels, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g, dtype=torch.float64)
    labels = torch.arange(n) % num_labels
    labels = labels[torch.randperm(n, generator=g)]
    same = labels[:, None] == labels[None]
    positive = same & ~torch.eye(n, dtype=torch.bool)
    assume(positive.any())
    expected = brute_semihard(x, positive, ~same, 0.2)
    assert triplet_semihard_loss(x, labels).item() == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_triplet_gradient_is_finite_with_duplicates():
    x = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], requires_grad=True)
    triplet_semihard_loss(x, torch.tensor([0, 0, 1])).backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("labels, match", [
    (torch.tensor([1, 1, 1]), "two distinct labels"),
    (torch.tensor([0, 1, 2]), "positive pair"),
    (torch.tensor([0, 1]), r"\[3\]"),
])
def test_triplet_bad_input(labels, match):
    with pytest.raises(ValueError, match=match):
        triplet_semihard_loss(torch.randn(3, 2), labels)


# ---------------------------------------------------------------- single-view TCN

def test_single_view_windows_and_anchors_without_negatives():
    # T = 14, positives within 1 step, negatives beyond 12 steps: only frames 0 and 13 have a
    # negative (each other), so the pairs are (0, 1) and (13, 12); every other anchor is left out.
    angles = [0, 50] + [100] * 10 + [30, 35]
    x = torch.tensor([unit(a) for a in angles], dtype=torch.float64)
    loss = single_view_tcn_loss(x, positive_window=1, negative_window=12)
    # (0, 1): d_ap = chord(50), only negative 35° away; (13, 12): d_ap = chord(5), negative 35°.
    expected = (max(chord_sq(50) - chord_sq(35) + 0.2, 0) + max(chord_sq(5) - chord_sq(35) + 0.2,
                                                                 0)) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-12)


@FAST
@given(st.integers(8, 40), st.integers(1, 3), st.integers(0, 4), st.integers(0, 2**31 - 1))
def test_single_view_matches_the_loop_reference(t, pos, extra, seed):
    neg = pos + 1 + extra
    assume(t > neg + 1)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(t, 3, generator=g, dtype=torch.float64)
    gap = (torch.arange(t)[:, None] - torch.arange(t)[None]).abs()
    positive = (gap <= pos) & (gap > 0)
    expected = brute_semihard(x, positive, gap > neg, 0.3)
    loss = single_view_tcn_loss(x, positive_window=pos, negative_window=neg, margin=0.3)
    assert loss.item() == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_single_view_timesteps_select_the_frames():
    x = torch.randn(30, 4, dtype=torch.float64)
    keep = torch.tensor([0, 2, 3, 9, 17, 25, 26, 29])
    loss = single_view_tcn_loss(x[keep], 2, 6, timesteps=keep)
    gap = (keep[:, None] - keep[None]).abs()
    expected = brute_semihard(x[keep], (gap <= 2) & (gap > 0), gap > 6, 0.2)
    assert loss.item() == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    ({"embeddings": torch.randn(13, 4)}, "no triplet fits 13 frames"),
    ({"embeddings": torch.randn(40, 4), "positive_window": 12}, "positive_window < negative"),
    ({"embeddings": torch.randn(40, 4), "positive_window": 0}, "1 <= positive_window"),
    ({"embeddings": torch.randn(40, 4, 1)}, r"2-D.*\(40, 4, 1\)"),
    ({"embeddings": torch.randn(40, 4), "timesteps": torch.arange(39)}, r"timesteps.*\[40\]"),
])
def test_single_view_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        single_view_tcn_loss(**kwargs)


def test_view_gap_on_a_constructed_case():
    from atnet_rl.losses import view_gap

    anchor = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    positive = anchor + torch.tensor([0.0, 1.0])
    # same moment: 1 each; other moments (a_i - p_j): 10, 25, 10, 34, 9, 18 -> mean 106 / 6
    assert view_gap(anchor, positive).item() == pytest.approx(6 / 106)
    assert view_gap(anchor, anchor).item() == 0.0
    labels = torch.tensor([0, 0, 1])  # pairs 0 and 1 share a moment: only 4 pairs differ
    assert view_gap(anchor, positive, labels).item() == pytest.approx(4 / (25 + 34 + 9 + 18))
    with pytest.raises(ValueError, match="at least two labels"):
        view_gap(anchor, positive, torch.zeros(3, dtype=torch.long))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.1, 10.0), st.floats(-5.0, 5.0))
def test_view_gap_ignores_scale_and_shift(seed, scale, shift):
    from atnet_rl.losses import view_gap

    g = torch.Generator().manual_seed(seed)
    anchor, positive = torch.randn(6, 4, generator=g), torch.randn(6, 4, generator=g)
    assume(view_gap(anchor, positive).item() > 1e-3)
    moved = view_gap(scale * anchor + shift, scale * positive + shift)
    assert moved.item() == pytest.approx(view_gap(anchor, positive).item(), rel=1e-4)


def test_time_contrastive_loss_adds_the_weighted_view_gap():
    from atnet_rl.losses import time_contrastive_loss, view_gap

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(12, 5))
    batch = {"anchor": torch.randn(4, 3, 2, 2), "positive": torch.randn(4, 3, 2, 2),
             "labels": torch.arange(4)}
    plain = time_contrastive_loss(model, batch)
    pulled = time_contrastive_loss(model, batch, view_gap_weight=0.5)
    a, p = model(batch["anchor"]), model(batch["positive"])
    assert (pulled - plain).item() == pytest.approx(0.5 * view_gap(a, p).item(), rel=1e-5)
