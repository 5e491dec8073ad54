"""Losses and update steps: BSACLoss (BSAC, SACAS, Mapping, delay-free SAC by keys),
ADSACLoss (AD-SAC) and VDPOLoss (VDPO), see docs/algorithms.md; NO_KEY switches an
optional loss key off (``loss.set_keys(valid=NO_KEY)``, docs/keys.md)."""

from torchrl_teleop.objectives.adsac import ADSACLoss
from torchrl_teleop.objectives.bsac import ALGORITHMS, BSACLoss, bsac_keys
from torchrl_teleop.objectives.keyed import NO_KEY
from torchrl_teleop.objectives.updater import BSACUpdater, LossUpdater
from torchrl_teleop.objectives.vdpo import VDPOLoss

__all__ = ["ADSACLoss", "ALGORITHMS", "BSACLoss", "BSACUpdater", "LossUpdater", "NO_KEY", "VDPOLoss", "bsac_keys"]
