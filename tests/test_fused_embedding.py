"""The fused forward of several AT-Nets (``FusedATNets``, ``FusedEmbedding``) against the nets run
one by one: the shipped embeddings, other ATNet variants, and a real pour env's rewards."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

import envs
from atnet_rl.agents import ExpertVideo, alignment_target, make_pour_env
from atnet_rl.agents.reward_sources import AlignmentTarget
from atnet_rl.assets import shipped_checkpoint, shipped_ensemble
from atnet_rl.nets import TCN, ATNet, load_embedding_net
from atnet_rl.nets.fused import FusedATNets, fusable
from atnet_rl.transforms import ATNetEmbedding, FusedEmbedding


@pytest.fixture(scope="module")
def shipped():
    """The default run's three nets: the state's embedding and the reward ensemble's members."""
    return [load_embedding_net(path).eval()
            for path in (shipped_checkpoint("atnet"), *shipped_ensemble())]


def separate(nets, images):
    with torch.no_grad():
        return torch.stack([net.eval()(images) for net in nets], dim=1)


@pytest.mark.parametrize("batch", [1, 10])
def test_the_shipped_nets_fused_give_their_own_embeddings(shipped, batch):
    # trained batch norms: the fold is tested on statistics far from the identity
    assert all(net.stages[0][1].running_var.sub(1).abs().max() > 0.1 for net in shipped)
    images = torch.rand(batch, 3, 64, 64, generator=torch.Generator().manual_seed(batch))
    fused = FusedATNets(shipped)
    with torch.no_grad():
        got = fused(images)
        got_channels_last = fused.to(memory_format=torch.channels_last)(
            images.contiguous(memory_format=torch.channels_last))
    expected = separate(shipped, images)
    torch.testing.assert_close(got, expected)
    torch.testing.assert_close(got_channels_last, expected)
    # the members do differ: a mix-up of two nets' weights would not pass
    assert (expected[:, 0] - expected[:, 1]).abs().max() > 0.1


def randomised_batch_norms(net: ATNet, seed: int) -> ATNet:
    generator = torch.Generator().manual_seed(seed)
    for module in net.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            size = module.num_features
            module.running_mean.copy_(torch.randn(size, generator=generator) * 0.5)
            module.running_var.copy_(torch.rand(size, generator=generator) + 0.5)
            module.weight.data.copy_(torch.randn(size, generator=generator))
            module.bias.data.copy_(torch.randn(size, generator=generator))
    return net


@pytest.mark.parametrize("kwargs", [
    dict(normalization="softmax"), dict(extended=True), dict(levels=(1, 3), embedding_dim=8),
])
def test_other_atnet_variants_fuse(kwargs):
    torch.manual_seed(0)
    nets = [randomised_batch_norms(ATNet(backbone="small", image_size=32, **kwargs), seed)
            for seed in range(3)]
    nets[1].train()  # fused as in eval mode: its batch norms use their running statistics
    images = torch.rand(4, 3, 32, 32)
    fused = FusedATNets(nets)
    torch.testing.assert_close(fused(images), separate(nets, images))


def test_only_one_small_atnet_config_fuses():
    small = ATNet(backbone="small", image_size=32)
    assert fusable([small, ATNet(backbone="small", image_size=32)])
    assert not fusable([small])
    assert not fusable([small, ATNet(backbone="small", image_size=32, embedding_dim=16)])
    assert not fusable([small, TCN(backbone="small", image_size=32)])
    with pytest.raises(ValueError, match="at least two ATNets"):
        FusedATNets([small, TCN(backbone="small", image_size=32)])


def test_the_fused_transform_writes_each_nets_embedding():
    torch.manual_seed(0)
    nets = [ATNet(backbone="small", image_size=32).eval() for _ in range(2)]
    frames = torch.randint(0, 256, (2, 3, 48, 48, 3), dtype=torch.uint8)
    sample = TensorDict(pixels=frames, next=TensorDict(pixels=frames.clone(), batch_size=[2, 3]),
                        batch_size=[2, 3])
    embedded = FusedEmbedding(nets, out_keys=["a", "b"]).forward(sample)
    assert "pixels" not in embedded.keys() and "pixels" not in embedded["next"].keys()
    for key, net in zip(["a", "b"], nets, strict=True):
        expected = ATNetEmbedding(net).embed(frames)
        torch.testing.assert_close(embedded[key], expected)
        torch.testing.assert_close(embedded["next", key], expected)
    with pytest.raises(ValueError, match="one out key per net"):
        FusedEmbedding(nets, out_keys=["a"])


def test_a_pour_env_with_fused_embeddings_pays_what_the_separate_ones_pay(shipped):
    """The default run's env (the shipped state embedding and its two-member reward ensemble, at
    64 px) with and without fusion, stepped by the same actions: the same observations and
    rewards up to float rounding."""
    frames = np.random.default_rng(0).integers(0, 256, (6, 64, 64, 3), dtype=np.uint8)
    video = ExpertVideo(frames, np.zeros((6, 6)), envs.__path__[0])
    target = alignment_target("embedding", video, ATNetEmbedding(shipped[0]))
    ensemble = tuple(
        (net, AlignmentTarget("embedding", f"ensemble_embedding_{k}",
                              alignment_target("embedding", video,
                                               ATNetEmbedding(net)).trajectory))
        for k, net in enumerate(shipped[1:]))
    actions = torch.rand(5, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    rollouts = {}
    for fuse in (False, True):
        env = make_pour_env(ATNetEmbedding(shipped[0]), target, image_size=64,
                            policy_camera="third_person_0", num_beads=4, max_episode_steps=5,
                            layout_seed=5, seed=3, reward_normalize=True,
                            reward_ensemble=ensemble, fuse_embeddings=fuse)
        try:
            fused = [t for t in env.transform if isinstance(t, FusedEmbedding)]
            assert len(fused) == fuse
            check_env_specs(env)
            env.set_seed(3)
            td = env.reset()
            steps = []
            for action in actions:
                td = env.step(td.set("action", action))
                steps.append(td.get("next").select("observation", "reward").clone())
                td = step_mdp(td)
            rollouts[fuse] = torch.stack(steps)
        finally:
            env.close()
    torch.testing.assert_close(rollouts[True]["observation"], rollouts[False]["observation"])
    torch.testing.assert_close(rollouts[True]["reward"], rollouts[False]["reward"])
