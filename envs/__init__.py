"""The Gymnasium side of ltmvo: ``VOSequenceEnv`` and the frame sources it plays.

Importing ``envs`` registers ``"ltmvo/VOSequence-v0"``. No ``max_episode_steps`` is set: an
episode ends with its frames (termination), so no time limit ever truncates it.
"""

import gymnasium as gym

from envs.vo_sequence import VOSequenceEnv

ENV_ID = "ltmvo/VOSequence-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="envs.vo_sequence:VOSequenceEnv")

__all__ = ["ENV_ID", "VOSequenceEnv"]
