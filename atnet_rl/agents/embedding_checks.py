"""Whether an embedding checkpoint fits the env it is to embed: architecture, image size, cameras.

A checkpoint records the architecture and config of its net, and (trained by
:mod:`atnet_rl.embedding_trainer` on this project's demos) the cameras its demos were seen by and
how the beads were drawn. An embedding used on other cameras or another drawing than it was
trained on gives numbers that mean nothing, so the recipes and the reward check refuse it first.
"""

from __future__ import annotations

from atnet_rl.config import InputError
from atnet_rl.nets import EmbeddingNet, architecture_class, check_image_size


class EmbeddingMismatchError(InputError):
    """The embedding checkpoint holds another architecture than the one asked for, or was trained
    on other cameras than the env's."""


def check_embedding(net: EmbeddingNet, architecture: str, image_size: int, source: str) -> None:
    """Raises unless ``net`` is ``architecture`` (:class:`EmbeddingMismatchError`) built for the
    env camera's ``image_size`` (:class:`atnet_rl.nets.ImageSizeError`)."""
    expected = architecture_class(architecture).architecture
    if net.architecture != expected:
        raise EmbeddingMismatchError(
            f"{source} holds a {net.architecture} embedding, expected {expected} "
            f"(embedding.architecture={architecture})"
        )
    check_image_size(net.image_size, image_size, f"the env camera (checkpoint {source})",
                     "env.image_size")


def check_cameras(checkpoint: dict, camera: str, source: str) -> None:
    """Raises :class:`EmbeddingMismatchError` unless the embedding in ``checkpoint`` was trained
    on demos seen by ``camera`` as the env has it (same eye, target and field of view). A
    checkpoint that names no cameras (trained on a user's videos) is taken as it is; one that
    does must also have been drawn as the env draws (``envs.scene.rendering``)."""
    from envs.recording import camera_specs, drawn_as, same_rendering
    from envs.scene import rendering

    trained = checkpoint.get("cameras") or {}
    if not trained:
        return
    if camera not in trained:
        raise EmbeddingMismatchError(
            f"{source} was trained on the cameras {sorted(trained)}, not on the env's policy "
            f"camera (env.policy_camera) {camera!r}: pick one of those or train an embedding for "
            "it (embedding.train=true)"
        )
    current = camera_specs([camera])[camera]
    if trained[camera] != current:
        raise EmbeddingMismatchError(
            f"{source} was trained on {camera!r} placed at {trained[camera]}, the env has it at "
            f"{current} (another camera framing): train an embedding for these cameras "
            "(embedding.train=true)"
        )
    if not same_rendering(checkpoint):
        raise EmbeddingMismatchError(
            f"{source} was trained on images drawn with {drawn_as(checkpoint)}, the env draws "
            f"{rendering()} (an earlier bead drawing): train an embedding for this env "
            "(embedding.train=true)"
        )
