"""What the losses with a delay-free SAC inside share (:class:`~torchrl_teleop.objectives.ADSACLoss`,
:class:`~torchrl_teleop.objectives.VDPOLoss`): :class:`InnerSACLoss`, which builds that
SAC (a :class:`~torchrl_teleop.objectives.BSACLoss` with actor and critics on the true
state), exposes its critics under the names torchrl's ``SoftUpdate`` looks for, and
gives the named parameter groups of one optimiser.

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl.objectives import SoftUpdate
    >>> from torchrl_teleop.modules import make_actor, make_critic
    >>> from torchrl_teleop.objectives import ADSACLoss
    >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
    >>> loss = ADSACLoss(make_actor("augmented", 8, spec), make_actor("belief", 5, spec), make_critic(5, 3), gamma=0.9)
    >>> type(loss.aux_sac).__name__, loss.gamma  # the inner SAC holds the critics and the discount
    ('BSACLoss', 0.9)
    >>> loss.qvalue_network is loss.aux_sac.qvalue_network
    True
    >>> [g["name"] for g in loss.param_groups(3e-4, critic_lr=1e-3)]
    ['actor', 'aux_actor', 'critic', 'alpha']
    >>> updater = SoftUpdate(loss, tau=0.005)  # moves loss.target_qvalue_network_params
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import ProbabilisticTensorDictSequential
from torch import nn

from torchrl.objectives.utils import ValueEstimators

from torchrl_teleop._checks import check_positive
from torchrl_teleop._compat import set_target_updater
from torchrl_teleop.objectives.bsac import BSACLoss
from torchrl_teleop.objectives.keyed import KeyedLoss

__all__ = ["InnerSACLoss"]


class InnerSACLoss(KeyedLoss):
    """A :class:`~torchrl_teleop.objectives.keyed.KeyedLoss` around a delay-free SAC.

    A subclass calls :meth:`_setup_inner_sac` once in its ``__init__``; the inner
    SAC's critics are then the loss's ``qvalue_network`` (online) and
    ``target_qvalue_network_params`` (target, moved by torchrl's ``SoftUpdate`` or
    :class:`~torchrl_teleop.objectives.LossUpdater`), and its ``gamma`` the loss's.
    The subclass lists its parameter groups in ``_named_groups``.
    """

    def _setup_inner_sac(
        self,
        name: str,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: nn.Module,
        *,
        spec_sources: tuple = (),
        action_spec=None,
        num_qvalue_nets: int = 2,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        gamma: float = 0.99,
        loss_function: str = "l2",
    ) -> BSACLoss:
        """Builds the inner SAC (a BSACLoss of ``actor_network`` and ``qvalue_network``) and
        registers it under ``name``. Without ``action_spec`` (for ``target_entropy="auto"``),
        the first ``spec`` of the ``spec_sources`` networks that has one is used. The other
        arguments are BSACLoss's. Returns the inner loss."""
        if action_spec is None:
            for source in spec_sources:
                action_spec = getattr(source, "spec", None)
                if action_spec is not None:
                    break
        inner = BSACLoss(
            actor_network,
            qvalue_network,
            num_qvalue_nets=num_qvalue_nets,
            action_spec=action_spec,
            alpha_init=alpha_init,
            fixed_alpha=fixed_alpha,
            target_entropy=target_entropy,
            gamma=gamma,
            loss_function=loss_function,
        )
        inner.declare_target_updater()  # the outer loss owns the update
        setattr(self, name, inner)
        self.__dict__["_sac_name"] = name
        # The critic and its target live in the inner loss; they are exposed here
        # under the names torchrl's SoftUpdate looks for.
        self.target_qvalue_network_params = inner.target_qvalue_network_params
        set_target_updater(self, "qvalue_network", False)
        return inner

    @property
    def _sac(self) -> BSACLoss:
        return self._modules[self.__dict__["_sac_name"]]

    @property
    def qvalue_network(self) -> nn.Module:
        return self._sac.qvalue_network

    @property
    def qvalue_network_params(self) -> TensorDict:
        """The online critic parameters (the source of the target's soft update)."""
        return self._sac.qvalue_network_params

    @property
    def gamma(self) -> float:
        return self._sac.gamma

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Only TD(0) (``make_value_estimator(ValueEstimators.TD0, gamma=...)`` sets the discount)."""
        if self.__dict__.get("_sac_name") not in self._modules:  # not set up yet
            return self
        self._sac.make_value_estimator(value_type, **hyperparams)
        self.value_type = ValueEstimators.TD0
        return self

    # ------------------------------------------------------------------ optimiser
    def _named_groups(self) -> list[tuple[str, list[nn.Parameter], str]]:
        """(group name, parameters, which lr) for :meth:`param_groups`; per subclass."""
        raise NotImplementedError

    def param_groups(
        self,
        lr: float = 3e-4,
        *,
        actor_lr: float | None = None,
        critic_lr: float | None = None,
        alpha_lr: float | None = None,
    ) -> list[dict]:
        """Named parameter groups for one ``torch.optim.Adam(loss.param_groups(...))``.

        Every parameter of the loss is in exactly one group; group names follow
        :class:`~torchrl_teleop.objectives.BSACUpdater` ("actor", "critic",
        "alpha") plus this loss's second actor. ``actor_lr`` applies to both
        actors, ``critic_lr`` to the critics, ``alpha_lr`` to the temperatures
        (no "alpha" group with ``fixed_alpha``); each defaults to ``lr``.
        """
        rates = {"lr": check_positive("lr", lr)}
        for name, value in (("actor_lr", actor_lr), ("critic_lr", critic_lr), ("alpha_lr", alpha_lr)):
            rates[name] = rates["lr"] if value is None else check_positive(name, value)
        return [{"name": name, "params": params, "lr": rates[which]} for name, params, which in self._named_groups() if params]

    # ------------------------------------------------------------------ masked means
    @staticmethod
    def _weights(valid: torch.Tensor | None, dtype) -> torch.Tensor | None:
        if valid is None:
            return None
        w = valid.to(dtype)
        return w / w.sum().clamp_min(1.0)

    @staticmethod
    def _mean_valid(v: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
        return v.mean() if weights is None else torch.dot(v, weights)
