"""Figures: exact helpers, the drawn colours of attention overlays, input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.image import imread

from atnet_rl import viz


def test_moving_average_exact_values():
    assert viz.moving_average([1.0, 2.0, 3.0, 4.0, 5.0], 3).tolist() == [1.0, 1.5, 2.0, 3.0, 4.0]
    assert viz.moving_average([7.0], 10).tolist() == [7.0]
    with pytest.raises(ValueError, match="window"):
        viz.moving_average([1.0], 0)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=40), st.integers(1, 12))
def test_moving_average_is_the_trailing_mean(values, window):
    got = viz.moving_average(values, window)
    want = [np.mean(values[max(0, i + 1 - window) : i + 1]) for i in range(len(values))]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_upsample_map_keeps_constants_and_sizes():
    up = viz.upsample_map(torch.full((2, 1, 4, 4), 0.25), (32, 32))
    assert up.shape == (2, 32, 32)
    np.testing.assert_allclose(up, 0.25, rtol=1e-6)
    left_right = torch.tensor([[[[0.0, 1.0]]]])  # [1, 1, 1, 2]
    up = viz.upsample_map(left_right, (1, 4))
    np.testing.assert_allclose(up[0, 0], [0.0, 0.25, 0.75, 1.0])
    with pytest.raises(ValueError, match=r"\[N, 1, h, w\]"):
        viz.upsample_map(torch.zeros(2, 3, 4, 4), (8, 8))


def _colour_fractions(path) -> tuple[float, float]:
    image = imread(path)[..., :3]
    # jet(1) = (0.5, 0, 0) and jet(0) = (0, 0, 0.5), at half opacity over black.
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    red = (r > 0.2) & (g < 0.05) & (b < 0.05)
    blue = (b > 0.2) & (g < 0.05) & (r < 0.05)
    return float(red.mean()), float(blue.mean())


def test_attention_overlay_draws_high_attention_red_and_low_blue(tmp_path):
    black = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
    hot = viz.attention_overlay_figure(black, {1: torch.ones(1, 1, 4, 4)}, tmp_path / "hot.png")
    cold = viz.attention_overlay_figure(black, {1: torch.zeros(1, 1, 4, 4)}, tmp_path / "c.png")
    red_hot, blue_hot = _colour_fractions(hot)
    red_cold, blue_cold = _colour_fractions(cold)
    assert red_hot > 0.05 and blue_hot < 0.01  # jet(1) is dark red
    assert blue_cold > 0.05 and red_cold < 0.01  # jet(0) is dark blue
    # per_map stretches a map to its own range: a faint map with one bright corner still shows.
    faint = torch.full((1, 1, 4, 4), 1e-3)
    faint[..., 0, 0] = 2e-3
    red_fixed, _ = _colour_fractions(
        viz.attention_overlay_figure(black, {1: faint}, tmp_path / "fixed.png"))
    red_stretched, _ = _colour_fractions(
        viz.attention_overlay_figure(black, {1: faint}, tmp_path / "s.png", scale="per_map"))
    assert red_fixed < 0.001 < red_stretched


def test_attention_overlay_layout_and_input_checks(tmp_path):
    frames = np.zeros((3, 32, 32, 3), np.uint8)
    maps = {level: torch.rand(3, 1, 8 // level, 8 // level) for level in (1, 2, 3)}
    path = viz.attention_overlay_figure(frames, maps, tmp_path / "fig4.png",
                                        row_labels=["first person", "third person", "unseen"])
    height, width = imread(path).shape[:2]
    assert width > height  # 4 columns, 3 rows
    with pytest.raises(ValueError, match="maps is empty"):
        viz.attention_overlay_figure(frames, {}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="uint8"):
        viz.attention_overlay_figure(frames.astype(np.float32), maps, tmp_path / "x.png")
    with pytest.raises(ValueError, match="row_labels has 1 entries for 3 rows"):
        viz.attention_overlay_figure(frames, maps, tmp_path / "x.png", row_labels=["a"])
    with pytest.raises(ValueError, match=r"maps\[1\] has 2 maps for 3 images"):
        viz.attention_overlay_figure(frames, {1: torch.rand(2, 1, 4, 4)}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="PNG"):
        viz.attention_overlay_figure(frames, maps, tmp_path / "x.jpg")
    assert not (tmp_path / "x.png").exists()


def test_alignment_strip(tmp_path):
    top = np.zeros((4, 16, 16, 3), np.uint8)
    bottom = np.full((4, 16, 16, 3), 255, np.uint8)
    path = viz.alignment_strip_figure(top, bottom, tmp_path / "strip.png",
                                      top_indices=[0, 1, 2, 3], bottom_indices=[0, 0, 2, 3])
    height, width = imread(path).shape[:2]
    assert width > 1.5 * height  # one wide strip: 4 columns, 2 rows
    with pytest.raises(ValueError, match="same non-zero number"):
        viz.alignment_strip_figure(top, bottom[:3], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="top_indices has 2 entries"):
        viz.alignment_strip_figure(top, bottom, tmp_path / "bad.png", top_indices=[0, 1])


def test_reward_curve_figure(tmp_path):
    curves = {"TCN": list(np.linspace(-10, -6, 50)), "AT-Net": list(np.linspace(-10, -3, 80))}
    path = viz.reward_curve_figure(curves, tmp_path / "fig5.png", window=10)
    assert imread(path).shape[2] in (3, 4)
    with pytest.raises(ValueError, match="curves is empty"):
        viz.reward_curve_figure({}, tmp_path / "e.png")
    with pytest.raises(ValueError, match="non-empty 1-D"):
        viz.reward_curve_figure({"a": []}, tmp_path / "e.png")


def test_validation_curve_figure(tmp_path):
    path = viz.validation_curve_figure({"AT-Net": ([100, 200], [0.2, 0.1]),
                                        "TCN": ([100, 200], [0.3, 0.25])},
                                       tmp_path / "val.png", target=0.25)
    assert path.is_file()
    with pytest.raises(ValueError, match="2 iterations and 1 values"):
        viz.validation_curve_figure({"x": ([1, 2], [0.1])}, tmp_path / "bad.png")
