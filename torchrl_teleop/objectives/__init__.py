"""Losses and update steps: BSACLoss (BSAC, SACAS, Mapping, delay-free SAC by keys)."""

from torchrl_teleop.objectives.bsac import ALGORITHMS, BSACLoss, bsac_keys
from torchrl_teleop.objectives.updater import BSACUpdater

__all__ = ["ALGORITHMS", "BSACLoss", "BSACUpdater", "bsac_keys"]
