"""Tests of atnet_rl.nets: shapes, attention semantics, parameter counts, checkpoints, inputs."""

from __future__ import annotations

import itertools
import json
import os

import pytest
import torch
import torchvision
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from atnet_rl.nets import (
    TCN,
    ATNet,
    EmbeddingNet,
    SpatialAttention,
    SpatialSoftmax,
    build_backbone,
    load_embedding_net,
    read_checkpoint,
    write_atomic,
)
from atnet_rl.nets.tcn import ShiftBatchNorm1d, ShiftBatchNorm2d

# Each backbone at a size that is cheap on a CPU; Inception up to Mixed_5d accepts >= 27 px.
SIZES = {"small": 64, "resnet18": 64, "inception_v3": 75}
ALL_LEVELS = [c for r in (1, 2, 3) for c in itertools.combinations((1, 2, 3), r)]


def images(batch: int, size: int) -> torch.Tensor:
    return torch.rand(batch, 3, size, size)


def frozen_backbone_weights(name: str) -> dict[str, torch.Tensor]:
    """A random torchvision state dict restricted to the layers the backbone keeps (small file)."""
    if name == "inception_v3":
        full = torchvision.models.inception_v3(weights=None, aux_logits=True, init_weights=False)
        kept = build_backbone(name).layers
    else:
        full = torchvision.models.resnet18(weights=None)
        kept = build_backbone(name).layers
    return {k: v for k, v in full.state_dict().items() if k.split(".")[0] in kept}


# ---------------------------------------------------------------- shapes


@pytest.mark.parametrize("levels", ALL_LEVELS)
@pytest.mark.parametrize("normalization", ["sigmoid", "softmax"])
def test_atnet_variant_shapes(levels, normalization):
    net = ATNet(backbone="small", levels=levels, normalization=normalization, image_size=64)
    embeddings, maps = net(images(3, 64), return_attention=True)
    assert embeddings.shape == (3, 32)
    sides = {1: 8, 2: 4, 3: 2}
    assert {level: tuple(m.shape) for level, m in maps.items()} == {
        level: (3, 1, sides[level], sides[level]) for level in levels
    }
    assert net.fc.in_features == len(levels) * net.config["width"]


def test_atnet_extended_has_two_more_convs_and_same_shapes():
    plain = ATNet(backbone="small", image_size=64)
    extended = ATNet(backbone="small", extended=True, embedding_dim=16, image_size=64)
    count = lambda net: sum(isinstance(m, nn.Conv2d) for m in net.stages.modules())  # noqa: E731
    assert count(extended) == count(plain) + 2
    embeddings, maps = extended(images(2, 64), return_attention=True)
    assert embeddings.shape == (2, 16)
    assert sorted(maps) == [1, 2, 3]


@pytest.mark.parametrize("backbone", sorted(SIZES))
@pytest.mark.parametrize("cls", [ATNet, TCN])
def test_every_backbone_forward(backbone, cls):
    size = SIZES[backbone]
    net = cls(backbone=backbone, image_size=size, embedding_dim=8)
    embeddings, maps = net(images(2, size), return_attention=True)
    assert embeddings.shape == (2, 8)
    assert torch.isfinite(embeddings).all()
    side = net.backbone.feature_size(size)
    if cls is TCN:
        assert maps == {}
    else:
        assert maps[1].shape == (2, 1, side, side)


@pytest.mark.parametrize("backbone", ["small", "resnet18"])
@pytest.mark.parametrize("size", [27, 64, 97])
def test_feature_size_matches_forward(backbone, size):
    backbone_net = build_backbone(backbone).eval()
    with torch.no_grad():
        out = backbone_net(images(1, size))[backbone_net.output_tap]
    side = backbone_net.feature_size(size)
    assert out.shape == (1, backbone_net.out_channels, side, side)


def test_inception_geometry():
    inception = build_backbone("inception_v3").eval()
    assert inception.feature_size(299) == 35  # the paper's 35x35x288
    assert inception.out_channels == 288
    with torch.no_grad():
        taps = inception(images(1, 75))
    assert list(taps) == list(inception.tap_channels)
    for name, tap in taps.items():
        assert tap.shape[1] == inception.tap_channels[name]
    assert taps["Mixed_5d"].shape[-1] == inception.feature_size(75) == 7
    ATNet(backbone="inception_v3", image_size=27).eval()(images(1, 27))  # smallest accepted size
    with pytest.raises(ValueError, match="too small"):
        ATNet(backbone="inception_v3", image_size=26)


# ---------------------------------------------------------------- parameter counts


def test_parameter_counts_match_paper():
    # Built at 299 px, counted without a forward pass.
    counts = {
        (backbone, extended): ATNet(
            backbone=backbone, extended=extended, image_size=299, freeze_backbone=True
        ).num_trainable_parameters()
        for backbone in ("inception_v3", "resnet18")
        for extended in (False, True)
    }
    assert counts[("inception_v3", False)] == 1_103_856
    assert abs(counts[("inception_v3", False)] / 1_082_000 - 1) < 0.10
    assert counts[("inception_v3", True)] == 1_520_336
    assert abs(counts[("inception_v3", True)] / 1_580_000 - 1) < 0.10
    assert abs(counts[("resnet18", False)] / 1_080_000 - 1) < 0.10
    tcn = TCN(backbone="inception_v3", image_size=299, freeze_backbone=True)
    # conv 288*512*9 + 512*512*9, fc 1024*2048 + 2048*32, BN shifts 2*512 + 2048 + 32, temperature
    assert tcn.num_trainable_parameters() == 5_852_193


# ---------------------------------------------------------------- gradients and freezing


@pytest.mark.parametrize("cls", [ATNet, TCN])
def test_gradients_reach_head_not_frozen_backbone(cls):
    net = cls(backbone="small", image_size=64, freeze_backbone=True)
    net(images(4, 64)).pow(2).sum().backward()
    assert all(p.grad is None for p in net.backbone.parameters())
    head = [(n, p) for n, p in net.named_parameters() if not n.startswith("backbone.")]
    assert head and all(p.grad is not None for _, p in head)
    if cls is ATNet:
        for name in ("attention.1.project.weight", "attention.3.score.weight", "fc.weight"):
            assert dict(head)[name].grad.abs().sum() > 0
    else:
        assert dict(head)["spatial_softmax.temperature"].grad.abs() > 0


def test_unfrozen_backbone_trains():
    net = ATNet(backbone="small", image_size=64)  # default: no pretrained file -> not frozen
    assert not net.backbone_frozen
    net(images(4, 64)).pow(2).sum().backward()
    assert all(p.grad is not None for p in net.backbone.parameters())


def test_frozen_backbone_stays_in_eval_mode():
    net = ATNet(backbone="small", image_size=64, freeze_backbone=True).train()
    assert net.training and net.stages.training
    assert not any(m.training for m in net.backbone.modules())
    frozen_bn = net.backbone.block1[1]
    head_bn = net.stages[0][1]
    before_frozen = frozen_bn.running_mean.clone()
    before_head = head_bn.running_mean.clone()
    net(images(4, 64))
    assert torch.equal(frozen_bn.running_mean, before_frozen)
    assert not torch.equal(head_bn.running_mean, before_head)
    net.eval().train(True)
    assert not net.backbone.training


def test_param_groups_cover_trainable_parameters_once():
    net = TCN(backbone="small", image_size=64, freeze_backbone=True)
    groups = net.param_groups()
    ids = [id(p) for group in groups for p in group["params"]]
    trainable = [id(p) for p in net.parameters() if p.requires_grad]
    assert sorted(ids) == sorted(trainable) and len(set(ids)) == len(ids)
    decayed = {id(p) for p in groups[0]["params"]}
    assert groups[0]["weight_decay"] == 1e-6 == TCN.weight_decay
    assert groups[1]["weight_decay"] == 0.0
    assert id(net.convs[1].weight) in decayed
    assert id(net.spatial_softmax.temperature) not in decayed
    assert id(net.convs[2].bias) not in decayed
    torch.optim.Adam(groups, lr=1e-4)
    assert ATNet.weight_decay == 1e-6


# ---------------------------------------------------------------- attention semantics


def test_spatial_attention_exact_values():
    block = SpatialAttention(local_channels=1, global_channels=1)
    with torch.no_grad():
        block.project.weight.fill_(2.0)
        block.project.bias.fill_(0.5)
        block.score.weight.fill_(1.0)
    local = torch.tensor([[[[0.0, 1.0], [-1.0, 2.0]]]])
    g = torch.tensor([[0.25]])
    vector, attention = block(local, g)
    projected = 2.0 * local + 0.5
    expected_map = torch.sigmoid(projected + 0.25)
    torch.testing.assert_close(attention, expected_map)
    torch.testing.assert_close(vector, (expected_map * projected).mean().view(1, 1))

    block.normalization = "softmax"
    vector, attention = block(local, g)
    weights = torch.softmax((projected + 0.25).flatten(), 0).view(1, 1, 2, 2)
    torch.testing.assert_close(attention, weights)
    torch.testing.assert_close(vector, (weights * projected).sum().view(1, 1))


@settings(max_examples=20, deadline=None)
@given(
    side=st.integers(1, 6),
    channels=st.integers(1, 5),
    scale=st.floats(0.1, 20.0),
    seed=st.integers(0, 1000),
)
def test_attention_map_ranges(side, channels, scale, seed):
    torch.manual_seed(seed)
    local = torch.randn(2, channels, side, side) * scale
    g = torch.randn(2, 4) * scale
    sigmoid_map = SpatialAttention(channels, 4, "sigmoid")(local, g)[1]
    assert ((sigmoid_map >= 0) & (sigmoid_map <= 1)).all()
    softmax_map = SpatialAttention(channels, 4, "softmax")(local, g)[1]
    torch.testing.assert_close(softmax_map.sum(dim=(2, 3)), torch.ones(2, 1))


@pytest.mark.parametrize("normalization", ["sigmoid", "softmax"])
def test_atnet_maps_ranges(normalization):
    net = ATNet(backbone="small", normalization=normalization, image_size=64)
    _, maps = net(images(3, 64), return_attention=True)
    for attention in maps.values():
        assert ((attention >= 0) & (attention <= 1)).all()
        if normalization == "softmax":
            torch.testing.assert_close(attention.sum(dim=(2, 3)), torch.ones(3, 1))


def test_spatial_softmax_exact_keypoints():
    features = torch.full((1, 2, 3, 5), -1e4)
    features[0, 0, 2, 0] = 0.0  # channel 0: last row, first column
    features[0, 1, 1, 4] = 0.0  # channel 1: middle row, last column
    keypoints = SpatialSoftmax()(features)
    torch.testing.assert_close(keypoints, torch.tensor([[1.0, -1.0, 0.0, 1.0]]))
    uniform = SpatialSoftmax()(torch.zeros(2, 3, 4, 4))
    torch.testing.assert_close(uniform, torch.zeros(2, 6))
    # Temperature: 2x the logits at temperature 2 equals the logits at temperature 1.
    logits = torch.randn(2, 3, 4, 4)
    hot = SpatialSoftmax(temperature=2.0)
    torch.testing.assert_close(hot(2 * logits), SpatialSoftmax()(logits))
    assert isinstance(hot.temperature, nn.Parameter)
    assert not isinstance(SpatialSoftmax(learnable=False).temperature, nn.Parameter)


def test_tcn_batch_norm_has_shift_but_no_scale():
    net = TCN(backbone="small", image_size=64)
    norms = [m for m in net.modules() if isinstance(m, ShiftBatchNorm1d | ShiftBatchNorm2d)]
    assert len(norms) == 4
    for norm in norms:
        assert norm.weight is None and isinstance(norm.bias, nn.Parameter)
        assert norm.eps == 1e-3 and norm.momentum == 0.001
    norm = ShiftBatchNorm1d(3, eps=1e-3, momentum=0.001)
    with torch.no_grad():
        norm.bias.copy_(torch.tensor([1.0, -2.0, 0.5]))
    x = torch.randn(8, 3)
    expected = (x - x.mean(0)) / torch.sqrt(x.var(0, unbiased=False) + 1e-3) + norm.bias
    torch.testing.assert_close(norm(x), expected)
    torch.testing.assert_close(norm.running_mean, 0.001 * x.mean(0))


# ---------------------------------------------------------------- checkpoints


@pytest.mark.parametrize(
    "make",
    [
        lambda: ATNet(backbone="small", levels=(1, 3), normalization="softmax", image_size=48),
        lambda: ATNet(backbone="small", extended=True, embedding_dim=8, image_size=64),
        lambda: TCN(backbone="small", embedding_dim=16, image_size=64, bn_momentum=0.01),
    ],
)
def test_checkpoint_round_trip(tmp_path, make):
    net = make()
    net(images(4, net.image_size))  # move the batch-norm statistics off their initial values
    net.eval()
    path = tmp_path / "sub" / "net.pt"
    net.save(path)
    assert [p.name for p in path.parent.iterdir()] == ["net.pt"]  # no temp file left
    for loaded in (type(net).from_checkpoint(path), load_embedding_net(path)):
        assert type(loaded) is type(net)
        assert loaded.config == net.config
        loaded.eval()
        x = images(3, net.image_size)
        with torch.no_grad():
            torch.testing.assert_close(loaded(x), net(x), rtol=0, atol=0)


def test_checkpoint_is_plain_and_extra_keys_ignored(tmp_path):
    net = TCN(backbone="small", image_size=64)
    checkpoint = net.checkpoint()
    assert set(checkpoint) == {"architecture", "config", "state_dict"}
    assert type(checkpoint["state_dict"]) is dict
    json.dumps(checkpoint["config"])
    checkpoint["step"] = 7
    checkpoint["optimizer"] = torch.optim.Adam(net.param_groups()).state_dict()
    path = tmp_path / "with_extras.pt"
    write_atomic(checkpoint, path)
    assert read_checkpoint(path)["step"] == 7
    assert isinstance(load_embedding_net(path), TCN)
    assert issubclass(TCN, EmbeddingNet) and isinstance(TCN.from_checkpoint(checkpoint), TCN)


def test_wrong_architecture_checkpoint_raises(tmp_path):
    path = tmp_path / "tcn.pt"
    TCN(backbone="small", image_size=64).save(path)
    with pytest.raises(ValueError, match=r"holds a TCN checkpoint, not ATNet"):
        ATNet.from_checkpoint(path)
    checkpoint = torch.load(path, weights_only=True)
    checkpoint["architecture"] = "VGG"
    write_atomic(checkpoint, path)
    with pytest.raises(ValueError, match="unknown architecture 'VGG'"):
        load_embedding_net(path)
    write_atomic({"config": {}}, path)
    with pytest.raises(ValueError, match="missing"):
        load_embedding_net(path)
    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        load_embedding_net(tmp_path / "nothing.pt")


def test_mismatched_state_dict_raises(tmp_path):
    checkpoint = ATNet(backbone="small", image_size=64).checkpoint()
    checkpoint["config"]["width"] = 64
    with pytest.raises(ValueError, match="state dict does not fit ATNet"):
        ATNet.from_checkpoint(checkpoint)


# ---------------------------------------------------------------- pretrained weights


def test_missing_pretrained_file_names_the_path(tmp_path):
    missing = tmp_path / "inception_v3_google.pth"
    with pytest.raises(FileNotFoundError, match="inception_v3_google.pth"):
        ATNet(backbone="inception_v3", image_size=299, pretrained=missing)
    with pytest.raises(FileNotFoundError, match=str(missing)):
        TCN(backbone="resnet18", image_size=64, pretrained=str(missing))


@pytest.mark.parametrize("backbone", ["inception_v3", "resnet18"])
def test_pretrained_file_is_loaded_and_not_needed_to_reload(tmp_path, backbone):
    weights = frozen_backbone_weights(backbone)
    path = tmp_path / f"{backbone}.pth"
    torch.save(weights, path)
    size = SIZES[backbone]
    net = ATNet(backbone=backbone, image_size=size, pretrained=path)
    assert net.backbone_frozen  # default: frozen iff pretrained
    name = "Conv2d_1a_3x3.conv.weight" if backbone == "inception_v3" else "layer2.0.conv1.weight"
    torch.testing.assert_close(net.backbone.state_dict()[name], weights[name], rtol=0, atol=0)
    assert net.config["pretrained"] == str(path)
    checkpoint = tmp_path / "net.pt"
    net.eval().save(checkpoint)
    os.remove(path)
    loaded = ATNet.from_checkpoint(checkpoint).eval()
    assert loaded.backbone_frozen and loaded.config["pretrained"] == str(path)
    x = images(2, size)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), net(x), rtol=0, atol=0)


def test_pretrained_file_of_another_architecture_raises(tmp_path):
    path = tmp_path / "resnet.pth"
    torch.save(frozen_backbone_weights("resnet18"), path)
    with pytest.raises(ValueError, match="not a Inception3 state dict"):
        ATNet(backbone="inception_v3", image_size=75, pretrained=path)
    torch.save([1, 2], path)
    with pytest.raises(ValueError, match="expected a state dict"):
        TCN(backbone="resnet18", image_size=64, pretrained=path)


# ---------------------------------------------------------------- bad arguments and inputs


@pytest.mark.parametrize("levels", [(), (4,), (0, 1), (1, 1), "12", (1.0, 2.0), [None]])
def test_bad_levels_raise(levels):
    with pytest.raises(ValueError, match="levels must be a non-empty subset"):
        ATNet(backbone="small", levels=levels, image_size=64)


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="normalization must be one of"):
        ATNet(backbone="small", normalization="tanh", image_size=64)
    with pytest.raises(ValueError, match="unknown backbone 'vgg'"):
        TCN(backbone="vgg", image_size=64)
    with pytest.raises(ValueError, match="embedding_dim"):
        TCN(backbone="small", embedding_dim=0, image_size=64)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (torch.rand(3, 64, 64), r"got shape \(3, 64, 64\)"),
        (torch.rand(2, 1, 64, 64), r"got shape \(2, 1, 64, 64\)"),
        (torch.rand(2, 64, 64, 3), r"got shape \(2, 64, 64, 3\)"),
        (torch.rand(2, 3, 32, 32), r"built for 64x64 images"),
        (torch.randint(0, 255, (2, 3, 64, 64), dtype=torch.uint8), "got dtype torch.uint8"),
        (torch.rand(2, 3, 64, 64) * 255, r"outside \[0, 1\]"),
        (torch.rand(2, 3, 64, 64) - 0.5, r"min -0\.\d+"),
        (torch.full((2, 3, 64, 64), float("nan")), "NaN 24576"),
        ([[0.0]], "got a list"),
        (torch.rand(0, 3, 64, 64), "empty batch"),
    ],
)
@pytest.mark.parametrize("cls", [ATNet, TCN])
def test_bad_images_raise(cls, bad, message):
    net = cls(backbone="small", image_size=64)
    with pytest.raises(ValueError, match=message):
        net(bad)


def test_float64_images_are_accepted():
    net = ATNet(backbone="small", image_size=64).eval()
    x = images(2, 64)
    with torch.no_grad():
        torch.testing.assert_close(net(x.double()), net(x))
