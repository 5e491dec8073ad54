"""The one table of the algorithms this library trains.

- ``bsac``, ``sacas``, ``mapping``, ``sac`` (delay-free): one loss,
  :class:`~torchrl_teleop.objectives.BSACLoss`, with other keys
  (:func:`~torchrl_teleop.objectives.bsac_keys`, the table of docs/keys.md);
- ``pbsac`` (predictive BSAC): BSAC whose augmented state also carries the nominal-model
  forecast of the current state (:class:`~torchrl_teleop.modules.controllers.NominalForecast`, the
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

from dataclasses import dataclass, field

__all__ = ["ALGORITHMS", "ALGORITHM_SPECS", "CONTROLLER_LABELS", "BSAC_LOSS_ALGORITHMS", "FORECAST_ALGORITHMS", "OWN_LOSS_ALGORITHMS",
           "POLICY_KEY", "RESIDUAL_ALGORITHMS", "AlgorithmSpec", "algorithm_spec", "check_algorithm", "deployed_as",
           "display_label"]


@dataclass(frozen=True)
class AlgorithmSpec:
    """One algorithm of the library: what its networks read, which loss trains it, which
    trainer options it takes, and how results name it.

    The trainer (:mod:`torchrl_teleop.trainers`), the evaluation, the policy files and every
    script read this entry; adding an algorithm is one entry in :data:`ALGORITHM_SPECS` and,
    where it needs one, a loss (see CONTRIBUTING.md).

    Example:
        >>> from torchrl_teleop.algorithms import algorithm_spec
        >>> s = algorithm_spec("sacas")
        >>> s.policy_key, s.critic_key, s.loss, s.label
        ('augmented', 'augmented', 'BSACLoss', 'SACAS')
    """

    name: str
    #: The name in tables and figures.
    label: str
    #: The key the policy reads at deployment (the actor's input).
    policy_key: str
    #: The key the critic reads (the privileged belief, or the actor's own input).
    critic_key: str
    #: The loss class in :mod:`torchrl_teleop.objectives`.
    loss: str = "BSACLoss"
    #: The augmented state carries the nominal-model forecast (FreeFloating only).
    forecast: bool = False
    #: The actor is a residual policy over the forecast's command.
    residual: bool = False
    #: Takes ``optim.n_step > 1`` (n-step targets; VDPO: for its reference critic).
    n_step: bool = True
    #: Delay-free: trained without the link, deployed on it as Mapping.
    delay_free: bool = False
    #: What it is, in one line.
    summary: str = field(default="", compare=False)
    #: The label where a figure spells the algorithm out (``display_label(name, long=True)``);
    #: "" for :attr:`label` itself.
    long_label: str = field(default="", compare=False)

    @property
    def bsac_loss(self) -> bool:
        """Trained by :class:`~torchrl_teleop.objectives.BSACLoss` (with other keys); takes
        BSACLoss's options (``optim.crossq``, ``optim.actor_every``)."""
        return self.loss == "BSACLoss"

    @property
    def second_actor(self) -> bool:
        """The loss trains a second actor on the belief (AD-SAC's auxiliary, VDPO's reference)."""
        return not self.bsac_loss


#: Every algorithm the trainer trains, by name (the order of the tables).
ALGORITHM_SPECS = {s.name: s for s in (
    AlgorithmSpec("bsac", "BSAC", "augmented", "belief",
                  summary="the actor on the augmented state, the critic on the privileged belief"),
    AlgorithmSpec("sacas", "SACAS", "augmented", "augmented", summary="SAC on the augmented state (actor and critic)",
                  long_label="SACAS (augmented SAC)"),
    AlgorithmSpec("mapping", "Mapping", "observation", "observation",
                  summary="SAC on the latest delayed observation", long_label="Mapping (SAC on the delayed observation)"),
    AlgorithmSpec("sac", "SAC (delay-free)", "observation", "observation", delay_free=True,
                  summary="SAC without the link (the ceiling); deployed on a link as Mapping"),
    AlgorithmSpec("pbsac", "Predictive BSAC", "augmented", "belief", forecast=True,
                  summary="BSAC whose augmented state carries the nominal-model forecast"),
    AlgorithmSpec("rbsac", "Residual BSAC", "augmented", "belief", forecast=True, residual=True,
                  summary="a residual policy over the predictive controller's command"),
    AlgorithmSpec("adsac", "AD-SAC", "augmented", "belief", loss="ADSACLoss", n_step=False,
                  summary="auxiliary-delay SAC: a belief actor's critic bootstraps the augmented one"),
    AlgorithmSpec("vdpo", "VDPO", "augmented", "belief", loss="VDPOLoss",
                  summary="variational delayed policy optimisation: behaviour cloning of a delay-free reference"),
)}

#: The algorithms BSACLoss trains (the same loss, other keys).
BSAC_LOSS_ALGORITHMS = tuple(n for n, s in ALGORITHM_SPECS.items() if s.bsac_loss)
#: The algorithms with a loss of their own.
OWN_LOSS_ALGORITHMS = tuple(n for n, s in ALGORITHM_SPECS.items() if not s.bsac_loss)
#: Every algorithm the recipe trains.
ALGORITHMS = tuple(ALGORITHM_SPECS)
#: The key each algorithm's policy reads at deployment.
POLICY_KEY = {n: s.policy_key for n, s in ALGORITHM_SPECS.items()}
#: The algorithms whose augmented state carries the nominal-model forecast (FreeFloating only).
FORECAST_ALGORITHMS = tuple(n for n, s in ALGORITHM_SPECS.items() if s.forecast)
#: The algorithms whose actor is a residual policy over the forecast's command.
RESIDUAL_ALGORITHMS = tuple(n for n, s in ALGORITHM_SPECS.items() if s.residual)

#: The run-folder suffixes of a training variant and how a label reads them
#: (``bsac-dr``: "BSAC, fault randomisation").
VARIANT_LABELS = {"-drf": "faults + friction randomised", "-dr": "fault randomisation",
                  "-ent-dr": "entropy target scaled, fault randomisation", "-ent-t": "entropy target scaled, cost of time",
                  "-ent": "entropy target scaled", "-n3": "3-step reference targets"}
#: The labels of the classical controllers that results set beside the learned policies.
CONTROLLER_LABELS = {"jacobian": "delayed Jacobian", "predictive": "predictor (nominal model)",
                     "oracle": "predictor (true model)"}


def algorithm_spec(algorithm: str) -> AlgorithmSpec:
    """The registry entry of ``algorithm`` (a ValueError naming the allowed values otherwise)."""
    return ALGORITHM_SPECS[check_algorithm(algorithm)]


def display_label(name: str, long: bool = False) -> str:
    """The label of an algorithm or of a training variant's folder label (``bsac-dr``) in
    tables and figures; ``long``: the label that spells the algorithm out, where the
    registry gives one (:attr:`AlgorithmSpec.long_label`), and a classical controller's
    (:data:`CONTROLLER_LABELS`). A name the registry does not know is returned as it is.

    Example:
        >>> display_label("sac"), display_label("bsac-dr"), display_label("jacobian")
        ('SAC (delay-free)', 'BSAC, fault randomisation', 'jacobian')
        >>> display_label("sacas", long=True), display_label("bsac", long=True)
        ('SACAS (augmented SAC)', 'BSAC')
        >>> display_label("rbsac-ent-dr"), display_label("jacobian", long=True)
        ('Residual BSAC, entropy target scaled, fault randomisation', 'delayed Jacobian')
    """
    if name in ALGORITHM_SPECS:
        spec = ALGORITHM_SPECS[name]
        return (spec.long_label or spec.label) if long else spec.label
    if long and name in CONTROLLER_LABELS:
        return CONTROLLER_LABELS[name]
    for suffix, text in VARIANT_LABELS.items():
        base = name[: -len(suffix)]
        if name.endswith(suffix) and base in ALGORITHM_SPECS:
            return f"{ALGORITHM_SPECS[base].label}, {text}"
    return name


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
