"""TorchRL transforms: AT-Net embeddings as observations, expert alignment as the reward."""

from atnet_rl.transforms.embedding import ATNetEmbedding
from atnet_rl.transforms.expert_reward import ExpertAlignmentReward

__all__ = ["ATNetEmbedding", "ExpertAlignmentReward"]
