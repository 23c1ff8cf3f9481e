"""Meta-World's own scripted policies as the suite's experts, one of them adapted."""

from __future__ import annotations

import warnings

import metaworld.policies
import numpy as np
from metaworld.policies.sawyer_peg_insertion_side_v3_policy import SawyerPegInsertionSideV3Policy

from lerobot_awm.envs.env import SuiteExpert
from lerobot_awm.envs.metaworld.env import MetaWorldEnv


class PegInsertionSidePolicy(SawyerPegInsertionSideV3Policy):
    """Meta-World's peg insertion, with a memory that it holds the peg.

    Meta-World's policy descends to the peg whenever the hand is more than 2.5 cm above the peg's grasp point,
    which is about how far above it the hand stops (its lowest height, 5 cm) and how far a lifted peg sags in
    the fingers: it pushes the peg across the table trying to go lower, or puts a lifted peg back down on the
    way to the hole, until time runs out (5 of 50 test scenes with Meta-World's own peg). This one
    counts the hand as down within 3 cm, then carries the peg until it leaves the hand, and pushes it in once
    the peg (not the hand, which it hangs below) is in line with the hole's centre."""

    DOWN = 0.03  # m: the hand is down at the peg when at most this far above its grasp point

    def __init__(self) -> None:
        super().__init__()
        self._holding = False  # the hand came down to the peg and has not lost it since

    def _desired_pos(self, o_d: dict[str, np.ndarray]) -> np.ndarray:
        hand, peg = o_d["hand_pos"], o_d["peg_pos"]
        hole = np.array([-0.35, o_d["goal_pos"][1], 0.16])  # Meta-World's: where the hand goes, past the hole
        if np.linalg.norm(hand[:2] - peg[:2]) > 0.04:
            self._holding = False
            return peg + np.array([0.0, 0.0, 0.3])
        if not self._holding:
            if abs(hand[2] - peg[2]) > self.DOWN:
                return peg
            self._holding = True
        if np.linalg.norm(peg[1:] - o_d["goal_pos"][1:]) > 0.03:
            return hole + np.array([0.4, 0.0, 0.0])
        return hole


class MetaWorldExpert(SuiteExpert):
    """The scripted policy for the env's task (a class of this module or of `metaworld.policies`, named in
    tasks.json), reading the env's privileged state."""

    env_class = MetaWorldEnv

    def __init__(self, env, policy: str | None = None) -> None:
        """`policy`: a class name of this module or of `metaworld.policies` instead of the task's (a benchmark
        compares Meta-World's own with the adapted one)."""
        super().__init__(env)
        name = policy or self.env.spec_task.expert
        self._policy_class = globals().get(name) or getattr(metaworld.policies, name)
        self._policy = self._policy_class()

    def reset(self) -> None:
        """A fresh policy per episode: Meta-World's are stateless, the adapted ones remember their phase."""
        self._policy = self._policy_class()

    def act(self) -> np.ndarray:
        with warnings.catch_warnings():
            # Meta-World's experts warn whenever their gain saturates the action; it is clipped here anyway.
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
            action = self._policy.get_action(self.env.privileged_state)
        return np.clip(action, -1.0, 1.0).astype(np.float32)  # (4,)
