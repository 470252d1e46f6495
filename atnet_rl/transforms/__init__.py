"""TorchRL transforms: AT-Net embeddings as observations, time in the state, expert alignment as
the reward."""

from atnet_rl.transforms.embedding import ATNetEmbedding
from atnet_rl.transforms.expert_reward import (
    ExpertAlignmentReward,
    WorstCaseReward,
    embed_trajectory,
)
from atnet_rl.transforms.fused_embedding import FusedEmbedding
from atnet_rl.transforms.time_feature import TimeFeature

__all__ = ["ATNetEmbedding", "ExpertAlignmentReward", "FusedEmbedding", "TimeFeature",
           "WorstCaseReward", "embed_trajectory"]
