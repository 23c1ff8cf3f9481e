"""Do the actions go where the world model says? A swap test shared by `diagnose` (expert frames) and
`explain` (closed loop).

The future-token activations a frame's chunk is sampled with (at the alignment layer) are replaced by ones the
model produced for another frame, with the same flow-matching noise. If the actions follow the world model,
the summed gripper motion of the executed chunk changes the way the readout's predicted gripper motion (now to
H ahead) changes: a cosine near 1; actions that ignore the future tokens give about 0. The replacement stays
on activations the model itself produces, unlike a small shift along the readout's gradient, which can leave
them and measure the DiT off its inputs.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot_awm.policy.objects import OBJECT_VOCABULARY

GRIPPER_CLASS = OBJECT_VOCABULARY.index("gripper")  # the slot-0 class the swap test needs (Meta-World)


def swap_faithfulness(
    policy, batch: dict, noise: Tensor, replacement: Callable[[Tensor], Tensor]
) -> list[float]:
    """Per frame of `batch` (slot 0 must be the gripper that action[:3] moves), the cosine between the changes
    of the predicted gripper motion and of the executed chunk's summed gripper actions when the frame's
    future-token activations (B, M, D) become `replacement(own activations)` (B, M, D). Frames whose
    prediction or actions do not change are left out."""
    steps = policy.config.n_action_steps
    own_actions = policy.predict_action_chunk(batch, noise=noise)[:, :steps, :3].sum(1)  # (B, 3)
    own = policy.last_future_activations  # (B, M, D)
    other = replacement(own)  # (B, M, D)
    other_actions = policy.predict_action_chunk(batch, noise=noise, future_token_offset=other - own)
    other_actions = other_actions[:, :steps, :3].sum(1)  # (B, 3)
    with torch.no_grad():
        d_motion = policy.predicted_motion(other)[:, 0] - policy.predicted_motion(own)[:, 0]  # (B, 3)
    d_actions = other_actions - own_actions  # (B, 3)
    changed = (d_motion.norm(dim=-1) > 1e-6) & (d_actions.norm(dim=-1) > 1e-6)
    return F.cosine_similarity(d_motion, d_actions, dim=-1)[changed].tolist()
