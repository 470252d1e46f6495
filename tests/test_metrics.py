import math
from fractions import Fraction

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from atnet_rl import metrics
from atnet_rl.metrics import (
    alignment_error,
    alignment_error_by_phase,
    alignment_errors,
    classification_error,
    kendall_tau,
)

FAST = settings(max_examples=25, deadline=None)


def column(values: list[float]) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)[:, None]


def brute_nearest(queries: torch.Tensor, candidates: torch.Tensor) -> list[int]:
    """Elementwise squared distances and a first-minimum scan: the definition, slowly."""
    d = ((queries[:, None, :] - candidates[None, :, :]) ** 2).sum(-1)
    return [min(range(d.shape[1]), key=lambda j, row=row: (row[j].item(), j)) for row in d]


def tau_b(x: list[int], y: list[int]) -> float:
    n = len(x)
    s = tx = ty = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx = (x[j] > x[i]) - (x[j] < x[i])
            dy = (y[j] > y[i]) - (y[j] < y[i])
            s += dx * dy
            tx += dx == 0
            ty += dy == 0
    pairs = n * (n - 1) // 2
    return s / math.sqrt((pairs - tx) * (pairs - ty))


# ---------------------------------------------------------------- alignment error

@FAST
@given(st.integers(2, 60), st.integers(1, 8), st.integers(2, 4), st.integers(0, 2**31 - 1))
def test_identical_views_align_perfectly(t, d, views, seed):
    x = torch.randn(t, d, generator=torch.Generator().manual_seed(seed)) * 100 + 50
    assert alignment_error([[x.clone() for _ in range(views)]]) == 0.0


@FAST
@given(st.integers(2, 120), st.integers(0, 2**31 - 1))
def test_reversed_view_closed_form(t, seed):
    x = torch.randn(t, 16, generator=torch.Generator().manual_seed(seed))
    # nn(t) = T-1-t, so the error is sum_t |2t - (T-1)| / T², exactly.
    expected = Fraction(sum(abs(2 * i - (t - 1)) for i in range(t)), t * t)
    assert alignment_error([[x, x.flip(0)]]) == float(expected)


def test_reversed_closed_form_values():
    # T even: 1/2; T odd = 2m+1: 2m(m+1) / T².
    x = torch.randn(7, 4)
    assert alignment_error([[x, x.flip(0)]]) == 24 / 49
    assert alignment_error([[x[:6], x[:6].flip(0)]]) == 0.5


def test_random_embeddings_give_about_one_third():
    g = torch.Generator().manual_seed(1)
    sequences = [[torch.randn(200, 8, generator=g), torch.randn(200, 8, generator=g)]
                 for _ in range(40)]
    assert alignment_error(sequences) == pytest.approx(1 / 3, abs=0.02)


def test_ties_go_to_the_lowest_index():
    # Every frame of view 1 is the same vector: nn(t) = 0, error = mean_t t / T = (T-1) / (2T).
    x = torch.randn(9, 5) * 1e3
    assert alignment_error([[x, x[:1].expand(9, 5).clone()]]) == 8 / 18
    # Duplicates later in the view lose to the first copy, even at large magnitudes where the
    # product form |a|²+|b|²-2ab cannot resolve them.
    view = torch.randn(6, 3) * 1e4 + 1e4
    candidates = torch.cat([view[3:4], view, view[3:4], view[1:2]])  # view[3] at 0, 4, 7
    nn = metrics._nearest_index(view, candidates)
    assert nn.tolist() == [1, 2, 3, 0, 5, 6]
    # torch.argmin, the reference's rule, also takes the first minimum.
    assert torch.tensor([3.0, 1.0, 1.0, 1.0]).argmin().item() == 1


@FAST
@given(st.integers(1, 40), st.integers(1, 40), st.integers(1, 6), st.sampled_from([1.0, 1e3]),
       st.booleans(), st.integers(0, 2**31 - 1))
def test_nearest_index_is_exact_whatever_the_block_size(q, c, d, scale, duplicates, seed):
    g = torch.Generator().manual_seed(seed)
    queries = torch.randn(q, d, generator=g) * scale
    candidates = torch.randn(c, d, generator=g) * scale + scale
    if duplicates:  # repeated candidates and queries sitting exactly on candidates
        candidates = candidates[torch.randint(0, c, (c,), generator=g)]
        queries[: min(q, c)] = candidates[: min(q, c)]
    expected = brute_nearest(queries, candidates)
    with pytest.MonkeyPatch.context() as patch:
        for block in (1 << 22, 7, 1):
            patch.setattr(metrics, "_BLOCK", block)
            assert metrics._nearest_index(queries, candidates).tolist() == expected


@pytest.mark.parametrize("seed", range(3))
def test_nearest_index_is_exact_far_from_the_origin(seed):
    # Points 1e4 from the origin, 0.05 apart: |a|²+|b|²-2ab in float32 is off by far more than the
    # gaps between candidates, the elementwise differences are exact.
    g = torch.Generator().manual_seed(seed)
    queries = 1e4 + 0.05 * torch.randn(50, 4, generator=g)
    candidates = 1e4 + 0.05 * torch.randn(60, 4, generator=g)
    expected = brute_nearest(queries, candidates)
    assert metrics._nearest_index(queries, candidates).tolist() == expected
    product = torch.addmm((candidates**2).sum(1), queries, candidates.T, alpha=-2).argmin(1)
    assert product.tolist() != expected  # the case does need the exact pass


def test_alignment_error_by_phase_on_constructed_cases():
    line = torch.arange(10.0)[:, None]
    stuck = torch.tensor([0.0, 1, 2, 3, 4, 0, 0, 0, 0, 0])[:, None]
    # frames 5-9 of `line` match frame 4 of `stuck`: offsets 1..5, mean 3, over T = 10
    assert alignment_error_by_phase([[line, stuck]], bins=2).tolist() == [0.0, 0.3]
    assert alignment_error_by_phase([[line, line]], bins=5).tolist() == [0.0] * 5
    # a reversed view: |2t - 9| / 10 per frame, bins of 2 frames
    assert alignment_error_by_phase([[line, line.flip(0)]], bins=5).tolist() == pytest.approx(
        [0.8, 0.4, 0.1, 0.4, 0.8])
    assert np.isnan(alignment_error_by_phase([[line[:3], line[:3]]], bins=5)).sum() == 2
    with pytest.raises(ValueError, match="bins"):
        alignment_error_by_phase([[line, line]], bins=0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([1, 2, 4, 5, 10, 20]))
def test_alignment_error_by_phase_averages_to_the_alignment_error(seed, bins):
    g = torch.Generator().manual_seed(seed)
    sequences = [[torch.randn(20, 3, generator=g) for _ in range(3)] for _ in range(2)]
    phases = alignment_error_by_phase(sequences, bins=bins)
    assert phases.mean().item() == pytest.approx(alignment_error(sequences))


def test_alignment_errors_per_sequence_and_pair_order():
    x = torch.randn(10, 4)
    per = alignment_errors([[x, x, x.flip(0)], [x, x.flip(0)]])
    assert [e.tolist() for e in per] == [[0.0, 0.5, 0.5], [0.5]]
    # Unweighted over (sequence, pair): (0 + .5 + .5 + .5) / 4.
    assert alignment_error([[x, x, x.flip(0)], [x, x.flip(0)]]) == 0.375


def test_views_are_trimmed_to_the_shortest():
    x = torch.randn(12, 4)
    assert alignment_error([[x, torch.cat([x[:8], torch.randn(20, 4)])[:8]]]) == 0.0
    assert alignment_error([[x[:8], torch.cat([x[:8], torch.randn(20, 4)])]]) == 0.0


BAD_SEQUENCES = [
    ([], "non-empty list of sequences"),
    (torch.randn(2, 10, 4), "non-empty list of sequences"),
    ([[torch.randn(10, 4)]], "sequence 0: expected at least 2 views, got 1"),
    ([torch.randn(10, 4)], "sequence 0: expected a list of per-view"),
    ([[torch.randn(10, 4), torch.randn(1, 4)]], r"sequence 0 view 1: expected at least 2 frames"),
    ([[torch.randn(10, 4), torch.randn(10, 5)]], r"sequence 0 view 1: expected embedding width "
                                                 r"D=4.*\(10, 5\)"),
    ([[torch.randn(10, 4)] * 2, [torch.randn(10, 3)] * 2], r"sequence 1 view 0.*D=4"),
    ([[torch.randn(10, 4), torch.full((10, 4), math.nan)]], "sequence 0 view 1: holds NaN or inf"),
    ([[torch.randn(10, 4), torch.full((10, 4), math.inf)]], "holds NaN or inf"),
    ([[torch.randn(10, 4, 1), torch.randn(10, 4)]],
     r"sequence 0 view 0: expected a 2-D.*\(10, 4, 1"),
    ([[torch.randn(10), torch.randn(10)]], r"2-D tensor \[T, D\], got shape \(10,\)"),
    ([[torch.randn(10, 4), [[0.0] * 4] * 10]], "expected a torch.Tensor"),
    ([[torch.randn(10, 4), torch.ones(10, 4, dtype=torch.long)]], "floating-point.*int64"),
]


@pytest.mark.parametrize("sequences, match", BAD_SEQUENCES)
def test_alignment_bad_input(sequences, match):
    with pytest.raises(ValueError, match=match):
        alignment_error(sequences)


# ---------------------------------------------------------------- classification error

# 1-D frames: (x, sequence, label a, label b). Worked out by hand in the comments of the test.
FRAMES = [
    (0.00, 0, 0, 0),
    (0.01, 0, 0, -1),  # the other view of frame 0 (same sequence): never a neighbour of it
    (0.30, 1, 1, 1),
    (0.35, 1, 0, 1),
    (5.00, 2, 1, 0),
    (5.20, 1, 1, 0),
    (0.32, 2, 1, -1),
]


def frames_case():
    x = column([f[0] for f in FRAMES])
    ids = torch.tensor([f[1] for f in FRAMES])
    labels = {"a": torch.tensor([f[2] for f in FRAMES]), "b": torch.tensor([f[3] for f in FRAMES])}
    return x, labels, ids


def test_classification_error_known_neighbours():
    x, labels, ids = frames_case()
    # Attribute a (all pooled). Neighbours among other sequences: 0 -> 2 (0.30, miss; frame 1 of
    # its own sequence would have been a hit), 1 -> 2 (miss), 2 -> 6 (hit), 3 -> 6 (miss),
    # 4 -> 5 (hit), 5 -> 4 (hit), 6 -> 2 (hit). Class 0: 0/3, class 1: 4/4 -> recall 1/2
    # (plain accuracy would be 4/7).
    # Attribute b pools frames 0, 2, 3, 4, 5 only: 0 -> 2 (miss), 2 -> 0 (miss), 3 -> 0 (miss),
    # 4 -> 5 (hit), 5 -> 4 (hit). Class 0: 2/3, class 1: 0/2 -> recall 1/3. (Were unlabelled
    # frame 6 a candidate, 2 and 3 would both pick it.)
    errors = classification_error(x, labels, ids)
    assert errors["a"] == pytest.approx(0.5, abs=1e-12)
    assert errors["b"] == pytest.approx(2 / 3, abs=1e-12)
    assert errors["mean"] == pytest.approx(7 / 12, abs=1e-12)
    assert list(errors) == ["a", "b", "mean"]


def test_drop_empty_classes_reproduces_the_reference():
    x, labels, ids = frames_case()
    # a: class 0 has no correct match and is dropped -> recall 1; b: class 1 dropped -> 2/3.
    errors = classification_error(x, labels, ids, drop_empty_classes=True)
    assert errors["a"] == pytest.approx(0.0, abs=1e-12)
    assert errors["b"] == pytest.approx(1 / 3, abs=1e-12)
    # Nothing matches at all: the reference averages nothing; recall is taken as 0.
    # (0 -> 1, 1 -> 0, 2 -> 3, 3 -> 2, every one a miss.)
    x2, y2 = column([0.0, 0.1, 1.0, 1.1]), torch.tensor([0, 1, 0, 1])
    ids2 = y2.clone()
    assert classification_error(x2, {"a": y2}, ids2, drop_empty_classes=True)["a"] == 1.0
    assert classification_error(x2, {"a": y2}, ids2)["a"] == 1.0


def test_sequence_names_and_ids_agree():
    x, labels, ids = frames_case()
    names = [f"demo_{i}" for i in ids.tolist()]
    assert classification_error(x, labels, names) == classification_error(x, labels, ids)


def test_classification_ties_go_to_the_lowest_index():
    # Frames 1 and 2 are identical and lie in different sequences; frame 0's neighbour is frame 1
    # (label 0, a hit) although sorting by sequence puts frame 2 first. 1 -> 2 and 2 -> 1 miss.
    # Class 0: 1/2, class 1: 0/1 -> error 0.75 (1.0 if the tie went to frame 2).
    x = column([0.0, 1.0, 1.0])
    errors = classification_error(x, {"a": torch.tensor([0, 0, 1])}, torch.tensor([0, 2, 1]))
    assert errors["a"] == 0.75


@FAST
@given(st.integers(2, 5), st.integers(1, 12), st.integers(0, 2**31 - 1))
def test_classification_matches_a_loop(sequences, frames, seed):
    g = torch.Generator().manual_seed(seed)
    n = sequences * frames
    x = torch.randn(n, 3, generator=g)
    ids = torch.arange(sequences).repeat_interleave(frames)[torch.randperm(n, generator=g)]
    y = torch.randint(-1, 3, (n,), generator=g)
    pooled = [i for i in range(n) if y[i] >= 0]
    assume(len({ids[i].item() for i in pooled}) >= 2)
    hits: dict[int, list[bool]] = {}
    for i in pooled:
        others = [j for j in pooled if ids[j] != ids[i]]
        j = others[brute_nearest(x[i:i + 1], x[others])[0]]
        hits.setdefault(y[i].item(), []).append(bool(y[j] == y[i]))
    recall = sum(sum(h) / len(h) for h in hits.values()) / len(hits)
    assert classification_error(x, {"y": y}, ids)["y"] == pytest.approx(1 - recall, abs=1e-12)


@pytest.mark.parametrize("embeddings, labels, ids, match", [
    (torch.randn(4, 2), {"a": torch.zeros(3, dtype=torch.long)}, torch.arange(4),
     r"labels\['a'\]: expected an integer tensor of shape \[4\].*\(3,\)"),
    (torch.randn(4, 2), {"a": torch.zeros(4)}, torch.arange(4), r"labels\['a'\].*float32"),
    (torch.randn(4, 2), {}, torch.arange(4), "non-empty dict"),
    (torch.randn(4, 2), {"mean": torch.zeros(4, dtype=torch.long)}, torch.arange(4), "reserved"),
    (torch.randn(4, 2), {"a": torch.zeros(4, dtype=torch.long)}, torch.arange(3),
     r"sequence_ids: expected shape \[4\].*\(3,\)"),
    (torch.randn(4, 2), {"a": torch.zeros(4, dtype=torch.long)}, ["s"] * 5, "expected 4 ids"),
    (torch.randn(4, 2), {"a": torch.zeros(4, dtype=torch.long)}, torch.zeros(4),
     "sequence_ids: expected an integer"),
    (torch.randn(4, 2), {"a": torch.zeros(4, dtype=torch.long)}, torch.zeros(4, dtype=torch.long),
     r"labels\['a'\]: labelled frames come from a single sequence"),
    (torch.randn(4, 2), {"a": torch.tensor([0, 1, -1, -1])}, torch.tensor([0, 0, 1, 1]),
     "single sequence"),
    (torch.randn(4, 2), {"a": torch.full((4,), -1)}, torch.arange(4), "no labelled frame"),
    (torch.tensor([[0.0, 1.0], [math.nan, 0.0]]), {"a": torch.zeros(2, dtype=torch.long)},
     torch.arange(2), "embeddings: holds NaN"),
    (torch.randn(4), {"a": torch.zeros(4, dtype=torch.long)}, torch.arange(4), "2-D"),
    (torch.randn(0, 2), {"a": torch.zeros(0, dtype=torch.long)}, torch.arange(0), "at least 1"),
])
def test_classification_bad_input(embeddings, labels, ids, match):
    with pytest.raises(ValueError, match=match):
        classification_error(embeddings, labels, ids)


# ---------------------------------------------------------------- Kendall's tau

def test_kendall_identical_and_reversed():
    x = torch.randn(40, 6)
    assert kendall_tau([[x, x.clone()]]) == 1.0
    assert kendall_tau([[x, x.flip(0)]]) == -1.0
    assert kendall_tau([x, x.clone(), x.clone()]) == 1.0  # XIRL form: all 6 ordered pairs
    assert kendall_tau([x, x.flip(0)]) == -1.0


@FAST
@given(st.lists(st.integers(0, 9), min_size=2, max_size=40), st.integers(1, 3))
def test_kendall_is_tau_b_of_the_matches(matched, stride):
    # Candidate frame k sits at k; query frame t sits on candidate matched[t]: nn(t) = matched[t].
    t = len(matched)
    matched = [min(m, t - 1) for m in matched]
    candidates, queries = column(list(range(t))), column(matched)
    kept = list(range(0, t, stride))
    assume(len(kept) >= 2)
    # With a stride, the kept query frames match among the kept candidate frames (ties: first).
    matches = [min(range(len(kept)), key=lambda j, m=matched[i]: (abs(kept[j] - m), j))
               for i in kept]
    if len(set(matches)) == 1:
        assert kendall_tau([[queries, candidates]], stride=stride) == 0.0  # undefined -> skipped
    else:
        expected = tau_b(list(range(len(kept))), matches)
        with pytest.MonkeyPatch.context() as patch:
            for block in (1 << 22, 5):
                patch.setattr(metrics, "_BLOCK", block)
                tau = kendall_tau([[queries, candidates]], stride=stride)
                assert tau == pytest.approx(expected)


def test_kendall_xirl_pairs_both_directions_and_skips_undefined():
    a = column([0.0, 1.0, 2.0, 3.0])
    b = column([3.0, 2.0, 1.0, 0.0, -1.0])  # lengths may differ in the XIRL form
    # a -> b: nn = [3, 2, 1, 0] (tau -1); b -> a: nn = [3, 2, 1, 0, 0] (tau-b < 0, with a tie).
    expected = (-1.0 + tau_b([0, 1, 2, 3, 4], [3, 2, 1, 0, 0])) / 2
    assert kendall_tau([a, b]) == pytest.approx(expected)
    flat = column([5.0, 5.0, 5.0])
    # flat -> a: every frame matches frame 3 (undefined, skipped); a -> flat: all match 0.
    assert kendall_tau([a, flat]) == 0.0


@pytest.mark.parametrize("sequences, match", BAD_SEQUENCES[:3] + BAD_SEQUENCES[4:])
def test_kendall_bad_multiview_input(sequences, match):
    with pytest.raises(ValueError, match=match):
        kendall_tau(sequences)


@pytest.mark.parametrize("sequences, kwargs, match", [
    ([torch.randn(10, 4)], {}, "at least 2 single-view sequences"),
    ([torch.randn(10, 4), torch.randn(10, 3)], {}, r"sequence 1: expected embedding width D=4"),
    ([torch.randn(10, 4), torch.randn(1, 4)], {}, "sequence 1: expected at least 2 frames"),
    ([torch.randn(10, 4), torch.randn(3, 4)], {"stride": 3}, "after stride=3, got 1"),
    ([torch.randn(10, 4), [torch.randn(3, 4)]], {}, "sequence 1: expected a torch.Tensor"),
    ([torch.randn(10, 4), torch.full((10, 4), math.inf)], {}, "sequence 1: holds NaN or inf"),
    ([torch.randn(10, 4), torch.randn(10, 4)], {"stride": 0}, "stride: expected an integer >= 1"),
])
def test_kendall_bad_input(sequences, kwargs, match):
    with pytest.raises(ValueError, match=match):
        kendall_tau(sequences, **kwargs)


# ---------------------------------------------------------------- matmul precision

PRECISIONS = ("highest", "high", "medium")


@pytest.fixture
def restore_matmul_precision():
    """Puts torch's float32 matmul settings (legacy and per-backend) back after the test."""
    legacy = torch.get_float32_matmul_precision()
    backends = [torch.backends.cuda.matmul, getattr(torch.backends.mkldnn, "matmul", None)]
    backends = [b for b in backends if hasattr(b, "fp32_precision")]
    saved = [b.fp32_precision for b in backends]
    yield
    torch.set_float32_matmul_precision(legacy)
    for backend, value in zip(backends, saved, strict=True):
        backend.fp32_precision = value


def drifting_views(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A 400 x 128 random walk far from the origin and a copy with noise far below its steps.

    Each frame's nearest frame of the copy is its own (steps ~0.1, noise ~0.01), but at
    ``|x| ~ 110`` rounding the product's inputs to bfloat16 moves the distances by ~100.
    """
    g = torch.Generator().manual_seed(seed)
    view = torch.randn(128, generator=g) * 10 + torch.cumsum(torch.randn(400, 128, generator=g)
                                                             * 0.01, dim=0)
    return view, view + torch.randn(400, 128, generator=g) * 1e-3


def test_matmul_input_rounding_per_precision():
    rounding = [metrics.matmul_input_rounding(torch.float32, p) for p in PRECISIONS]
    assert rounding == [0.0, 2.0**-10, 2.0**-7]
    # The per-backend names mean the same; float64 products are never rounded.
    assert [metrics.matmul_input_rounding(torch.float32, p) for p in ("ieee", "tf32", "bf16")] \
        == rounding
    assert metrics.matmul_input_rounding(torch.float64, "medium") == 0.0
    with pytest.raises(ValueError, match="unknown float32 matmul precision 'fast'"):
        metrics.matmul_input_rounding(torch.float32, "fast")


def test_bfloat16_inputs_exceed_the_full_precision_bound():
    # What "medium" does on a CPU or GPU with bfloat16 units, computed by hand so that the test
    # means the same on any machine: inputs rounded to bfloat16, products summed exactly.
    query, candidate = drifting_views()
    weights = torch.cat([candidate * -2, candidate.pow(2).sum(1, keepdim=True)], dim=1)
    augmented = torch.cat([query, torch.ones(len(query), 1)], dim=1)
    exact = weights.double() @ augmented.double().T
    rounded = weights.bfloat16().double() @ augmented.bfloat16().double().T
    scale = (query.norm(dim=1) + candidate.norm(dim=1).max()).double().pow(2)
    full_precision = 8 * (128 + 3) * torch.finfo(torch.float32).eps / 2 * scale
    error = (rounded - exact).abs()
    assert bool((error > full_precision).any())  # the old bound does not cover "medium"
    # The input rounding the bound function gives for "medium" does (|w.q| <= (|q| + |c|)^2).
    unit = metrics.matmul_input_rounding(torch.float32, "medium")
    assert bool((error <= 3 * unit * scale).all())
    # And it changes neighbours: far more than the elementwise search would ever disagree on.
    wrong = (rounded.argmin(0) != torch.arange(len(query))).sum().item()
    assert wrong > 100
    assert metrics._nearest_index(query, candidate).tolist() == list(range(len(query)))


@pytest.mark.parametrize("precision", PRECISIONS)
def test_metrics_are_exact_at_every_matmul_precision(precision, restore_matmul_precision):
    query, noisy = drifting_views()
    far = noisy.flip(0)
    torch.set_float32_matmul_precision("highest")
    reference = (alignment_error([[query, noisy], [query, far]]),
                 kendall_tau([[query, noisy], [query, far]]), kendall_tau([query, far]))
    assert reference[:2] == (alignment_error([[query.double(), noisy.double()],
                                              [query.double(), far.double()]]), 0.0)
    full = query @ noisy.T
    torch.set_float32_matmul_precision(precision)
    product = query @ noisy.T
    # Where this machine does round the inputs (bfloat16 matrix units: "medium" on recent x86),
    # the plain float32 product picks other neighbours: the case the search must survive. A CPU
    # without such units computes "medium" as "highest" (whose product already differs from the
    # float64 one in the last bits, so that is not the comparison).
    reduced = not torch.equal(product, full)
    if reduced and precision == "medium":
        distances = noisy.pow(2).sum(1) - 2 * product
        assert (distances.argmin(1) != torch.arange(400)).sum().item() > 100
    assert alignment_error([[query, noisy]]) == 0.0
    assert kendall_tau([[query, noisy]]) == 1.0
    assert (alignment_error([[query, noisy], [query, far]]),
            kendall_tau([[query, noisy], [query, far]]), kendall_tau([query, far])) \
        == reference


def test_per_backend_bfloat16_setting_is_honoured(restore_matmul_precision):
    # The newer per-backend switch (and mixing it with the legacy one, which makes torch's
    # global getter raise) must not slip past the check either.
    backend = getattr(torch.backends.mkldnn, "matmul", None)
    if not hasattr(backend, "fp32_precision"):
        pytest.skip("this torch has no per-backend float32 matmul precision")
    query, noisy = drifting_views(1)
    backend.fp32_precision = "bf16"
    assert metrics._matmul_precision(query.device) == "bf16"
    assert alignment_error([[query, noisy]]) == 0.0
    assert kendall_tau([[query, noisy]]) == 1.0
