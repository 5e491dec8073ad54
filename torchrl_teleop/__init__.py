"""torchrl-teleop: TorchRL components for RL under teleoperation time delays.

========================= ==========================================================================
where                     what
========================= ==========================================================================
``transforms``            the delay stack (ObservationDelay, ActionDelay, AugmentState) and faults
``envs``                  FreeFloating, its faults, the Gymnasium registration and wrappers
``objectives``            BSACLoss, ADSACLoss, VDPOLoss and their updaters
``modules``               networks and the model-based controllers
``trainers``              the config, run folder, checkpoint, hooks and the off-policy trainer
``link``                  the live three-process link (agent, relay, robot)
``algorithms``            the algorithm registry (:class:`~torchrl_teleop.algorithms.AlgorithmSpec`)
``env_factory``           :class:`~torchrl_teleop.env_factory.DelayConfig` and ``make_env``
``evaluation``            batched deterministic evaluation
``policies``              policy files (save, load, check); ``policies.pretrained``: the shipped policies
``scenarios``             the named links (``c-6``, ``r-32``) and the held-out seed
``files``                 atomic writes and provenance
========================= ==========================================================================
"""

from torchrl_teleop import _moved

_moved.install()

__version__ = "0.1.0"
