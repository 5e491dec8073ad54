"""The one table of the algorithms this library trains.

- ``bsac``, ``sacas``, ``mapping``, ``sac`` (delay-free): one loss,
  :class:`~torchrl_teleop.objectives.BSACLoss`, with other keys
  (:func:`~torchrl_teleop.objectives.bsac_keys`, the table of docs/keys.md);
- ``pbsac`` (predictive BSAC): BSAC whose augmented state also carries the nominal-model
  forecast of the current state (:class:`~torchrl_teleop.controllers.NominalForecast`, the
  predictor's own prediction), FreeFloating only;
- ``rbsac`` (residual predictive BSAC): predictive BSAC whose forecast also carries the
  predictive controller's command, and whose actor is a residual policy over it
  (:class:`~torchrl_teleop.modules.ResidualBox`): it starts as the predictor and learns
  a correction, FreeFloating only;
- ``adsac``, ``vdpo``: losses of their own
  (:class:`~torchrl_teleop.objectives.ADSACLoss`, :class:`~torchrl_teleop.objectives.VDPOLoss`),
  on BSAC's env (the augmented state and the belief).

    >>> from torchrl_teleop.algorithms import POLICY_KEY, check_algorithm
    >>> POLICY_KEY[check_algorithm("vdpo")]
    'augmented'
    >>> check_algorithm("ppo")
    Traceback (most recent call last):
    ...
    ValueError: algorithm='ppo' is not supported; allowed values: ['bsac', 'sacas', 'mapping', 'sac', 'pbsac', 'rbsac', 'adsac', 'vdpo']
"""

from __future__ import annotations

__all__ = ["ALGORITHMS", "BSAC_LOSS_ALGORITHMS", "FORECAST_ALGORITHMS", "OWN_LOSS_ALGORITHMS", "POLICY_KEY",
           "RESIDUAL_ALGORITHMS", "check_algorithm", "deployed_as"]

#: The algorithms BSACLoss trains (the same loss, other keys).
BSAC_LOSS_ALGORITHMS = ("bsac", "sacas", "mapping", "sac", "pbsac", "rbsac")
#: The algorithms with a loss of their own.
OWN_LOSS_ALGORITHMS = ("adsac", "vdpo")
#: Every algorithm the recipe trains.
ALGORITHMS = BSAC_LOSS_ALGORITHMS + OWN_LOSS_ALGORITHMS
#: The key each algorithm's policy reads at deployment.
POLICY_KEY = {"bsac": "augmented", "sacas": "augmented", "mapping": "observation", "sac": "observation",
              "adsac": "augmented", "vdpo": "augmented", "pbsac": "augmented",
              "rbsac": "augmented"}
#: The algorithms whose augmented state carries the nominal-model forecast (FreeFloating only).
FORECAST_ALGORITHMS = ("pbsac", "rbsac")
#: The algorithms whose actor is a residual policy over the forecast's command.
RESIDUAL_ALGORITHMS = ("rbsac",)


def check_algorithm(algorithm: str, allowed=ALGORITHMS) -> str:
    """``algorithm`` if it is one of ``allowed`` (default: every algorithm), else a ValueError naming them."""
    if algorithm not in allowed:
        raise ValueError(f"algorithm={algorithm!r} is not supported; allowed values: {list(allowed)}")
    return algorithm


def deployed_as(algorithm: str) -> str:
    """The algorithm whose env a policy of ``algorithm`` is evaluated in on a delayed link:
    delay-free SAC reads the latest observation that arrived, as Mapping does; every other
    policy acts in its own algorithm's env.

    Example:
        >>> from torchrl_teleop.algorithms import deployed_as
        >>> deployed_as("sac"), deployed_as("vdpo")
        ('mapping', 'vdpo')
    """
    return "mapping" if check_algorithm(algorithm) == "sac" else algorithm
