"""The HER replay buffer that stores each frame once, and the reward labellers it relabels goals with."""

from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer, EncoderHerSamples
from sb3_pixgoal.her.labellers import (
    EnvRewardLabeller,
    LatentRewardLabeller,
    OracleRewardLabeller,
    RewardLabeller,
    make_labeller,
)

__all__ = [
    "EncoderHerReplayBuffer",
    "EncoderHerSamples",
    "EnvRewardLabeller",
    "LatentRewardLabeller",
    "OracleRewardLabeller",
    "RewardLabeller",
    "make_labeller",
]
