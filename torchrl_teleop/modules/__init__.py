"""The policies' building blocks: the networks (:mod:`~torchrl_teleop.modules.networks`:
actors, critic ensembles, the residual box) and the model-based controllers
(:mod:`~torchrl_teleop.modules.controllers`: the delayed Jacobian law, the nominal-model
predictor and its forecast, MPC), all TensorDict modules that read an env's keys.

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl_teleop.modules import make_actor
    >>> make_actor("augmented", 56, Bounded(-torch.ones(3), torch.ones(3), (3,))).in_keys
    ['augmented']
"""

from torchrl_teleop.modules.networks import (
    EnsembleQNet,
    ListEnsemble,
    ResidualBox,
    as_ensemble,
    make_actor,
    make_critic,
    mlp,
    orthogonal_init_,
)

__all__ = ["EnsembleQNet", "ListEnsemble", "ResidualBox", "as_ensemble", "make_actor", "make_critic", "mlp",
           "orthogonal_init_"]
