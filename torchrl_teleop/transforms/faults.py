"""Fault and noise transforms: the robustness scenarios of the BSAC paper
(Section IV-C and IV-D, Tables III-X) as composable TorchRL transforms.

The robot-side faults (:class:`~torchrl_teleop.envs.BaseMass`,
:class:`~torchrl_teleop.envs.BaseMassDecay`) live beside FreeFloatingEnv in
``torchrl_teleop.envs`` (on the joint-failure base of :mod:`.fault_base`). The link faults
(:class:`PacketLoss`, :class:`CommInterruption`) are :class:`LinkFault` s,
given to a link as its ``fault`` argument.

Where each one acts, and so where it goes in a ``Compose`` with the delay
transforms (``experiment.make_env``'s ``transforms_before`` sit between the
robot and the link, ``transforms_after`` on the agent's side):

===========================================  =====================  ==========================================
transform                                    acts on                place
===========================================  =====================  ==========================================
:class:`~torchrl_teleop.envs.BaseMass`       the robot (mass)       anywhere (robot side by convention)
:class:`~torchrl_teleop.envs.BaseMassDecay`  the robot              anywhere, after BaseMass if both
:class:`PeriodicJointFailure`                the applied command    before ActionDelay (its inverse then runs
:class:`RandomJointFailure`                  the applied command    after ActionDelay's, on the command that
:class:`ActionNoise`                         the executed command   arrived at the robot)
:class:`ObservationNoise`                    the telemetry          before ObservationDelay (every packet
                                                                    carries its own reading error)
:class:`PacketLoss`                          a link                 ``fault=`` of ObservationDelay/ActionDelay,
:class:`CommInterruption`                    a link                 or in the Compose of an ObservationDelay
===========================================  =====================  ==========================================

Per-env state: the transforms that follow a schedule keep a per-env step
counter in the tensordict (``"fault_clock"``, steps since the env's reset, as
torchrl's ``StepCounter`` does), so they survive ``ParallelEnv`` workers,
collectors and partial resets; the link faults use the per-env clock of
their link's channel. Random draws use torch's global generator, so
``torch.manual_seed`` makes a scenario reproducible.

Example (Table IV, joint 1 failing 10 of every 20 steps, under delay 6)::

    >>> import torch
    >>> from torchrl_teleop.env_factory import DelayConfig, make_env
    >>> from torchrl_teleop.transforms import PeriodicJointFailure, PacketLoss
    >>> env = make_env("bsac", DelayConfig(delay=6), num_envs=2, seed=0,
    ...                transforms_before=[PeriodicJointFailure(10, joints=[0])],
    ...                transforms_after=[PacketLoss(0.5)])
    >>> td = env.rollout(20)
    >>> td["next", "joint_failed"][0, :, 0].int().tolist()  # joint 1 off at steps 0..9
    [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    >>> bool(td["next", "joint_failed"][..., 1:].any())     # joints 2 and 3 never
    False
"""

from __future__ import annotations


import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import Compose, Transform

from torchrl_teleop._checks import check_float, check_int

from ._common import flatten_transforms, preceding_transforms
from .fault_base import ClockMixin, JointFailureBase
from ._link import LinkFault
from .observation_delay import ObservationDelay

__all__ = [
    "PeriodicJointFailure",
    "RandomJointFailure",
    "ActionNoise",
    "ObservationNoise",
    "PacketLoss",
    "CommInterruption",
]

class PeriodicJointFailure(ClockMixin, JointFailureBase):
    """The chosen joints apply zero torque during the first ``duration``
    steps of every ``period`` steps of an episode (Table IV: T0 = 20,
    T1 = 5, 10, 15; joint 1, 2, 3 or all three).

    Joint ``j`` fails at robot step ``t`` (steps since the env's reset) iff
    ``t % period < duration``: steps ``0..duration-1``, ``period..period+duration-1``, ...
    The counter lives in the tensordict (``clock_key``), so partial resets
    restart the pattern of the reset envs only.

    Args:
        duration (int): ``T1``, failed steps per period, in ``[0, period]``.
        period (int, optional): ``T0``, ``>= 1``. Defaults to 20.

    Keyword Args:
        joints (int, sequence of int or None, optional): the failing joints as
            0-based indices into the action (the paper's joint 1 is ``0``).
            Defaults to ``None``: every joint.
        action_key (NestedKey, optional): defaults to ``"action"``.
        clock_key (NestedKey, optional): the step counter. Defaults to ``"fault_clock"``.
        failed_key (NestedKey or None, optional): where the ``(*B, n_act)`` bool
            mask of failed joints of each step goes (in ``"next"``). Defaults to
            ``"joint_failed"``; ``None`` writes none.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_teleop.transforms import PeriodicJointFailure
        >>> t = PeriodicJointFailure(5, period=20, joints=[0, 2])
        >>> td = TensorDict(action=torch.ones(3), fault_clock=torch.tensor([4]))
        >>> t.inv(td)["action"].tolist()   # step 4 of 20: joints 1 and 3 off
        [0.0, 1.0, 0.0]
        >>> td["fault_clock"] = torch.tensor([5])
        >>> t.inv(td)["action"].tolist()
        [1.0, 1.0, 1.0]
    """

    def __init__(self, duration: int, period: int = 20, *, joints=None, action_key="action",
                 clock_key="fault_clock", failed_key="joint_failed"):
        period = check_int("period", period, 1)
        duration = check_int("duration", duration, 0, period)
        super().__init__(joints, action_key=action_key, failed_key=failed_key)
        self.period, self.duration = period, duration
        self.clock_key = unravel_key(clock_key)

    def _failed(self, tensordict, action):
        clock = self._clock(tensordict)
        return (clock % self.period) < self.duration  # (*B, 1), broadcast over joints

    def _step(self, tensordict, next_tensordict):
        next_tensordict.set(self.clock_key, self._clock(tensordict) + 1)
        return super()._step(tensordict, next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        self._clock_reset(tensordict, tensordict_reset)
        return super()._reset(tensordict, tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        self._clock_spec(observation_spec)
        return super().transform_observation_spec(observation_spec)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(duration={self.duration}, period={self.period}, joints={self.joints})"


class RandomJointFailure(JointFailureBase):
    """Each chosen joint fails (zero torque) independently with probability
    ``prob`` at every step (Table V: q = 0.2, 0.5, 0.8).

    Args:
        prob (float): ``q``, in ``[0, 1]``.

    Keyword Args:
        joints, action_key, failed_key: as in :class:`PeriodicJointFailure`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_teleop.transforms import RandomJointFailure
        >>> _ = torch.manual_seed(0)
        >>> out = RandomJointFailure(0.5).inv(TensorDict(action=torch.ones(10000, 3), batch_size=[10000]))
        >>> round(1 - out["action"].mean().item(), 1)  # fraction of failed joint-steps
        0.5
    """

    def __init__(self, prob: float, *, joints=None, action_key="action", failed_key="joint_failed"):
        prob = check_float("prob", prob, 0.0, 1.0)
        super().__init__(joints, action_key=action_key, failed_key=failed_key)
        self.prob = prob

    def _failed(self, tensordict, action):
        return torch.rand(action.shape, device=action.device) < self.prob

    def __repr__(self) -> str:
        return f"{type(self).__name__}(prob={self.prob}, joints={self.joints})"


# ================================================================ noise
class ActionNoise(Transform):
    """Adds Gaussian noise N(0, std^2) to the command the robot executes
    (Table IX: std = 0.1 .. 0.5 on torques limited to +/-0.5 N m).

    An inverse transform on the action: before ActionDelay in the Compose it
    acts on the command that arrived at the robot. It does not clip: the env
    does (FreeFloatingEnv clips to the torque limits, as real motors saturate).

    Args:
        std (float): ``delta``, >= 0.

    Keyword Args:
        action_key (NestedKey, optional): defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_teleop.transforms import ActionNoise
        >>> _ = torch.manual_seed(0)
        >>> out = ActionNoise(0.3).inv(TensorDict(action=torch.zeros(10000, 3), batch_size=[10000]))
        >>> round(out["action"].std().item(), 2)
        0.3
    """

    def __init__(self, std: float, *, action_key="action"):
        std = check_float("std", std, 0.0)
        action_key = unravel_key(action_key)
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.std = std

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        if self.std == 0.0:
            return action
        return action + self.std * torch.randn_like(action)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(std={self.std})"


class ObservationNoise(Transform):
    """Adds Gaussian noise N(0, std^2) to every component of the observation
    (Table VI: std = 0.005 .. 0.025; the paper's s_noise(t) = s_t + s_Delta(t)).

    Where it enters: put it before ObservationDelay (robot side). The noise is
    the sensor's reading error, so each telemetry packet carries its own draw,
    delayed with the packet, and a held packet keeps its noise while it is
    held (an agent-side noise would redraw it at every step). The belief
    written by ObservationDelay is then the noisy reading too; the actor (which
    reads ``"augmented"``) is what these scenarios test.

    A bounded observation spec becomes unbounded (noise leaves any bound).

    Args:
        std (float): ``delta``, >= 0.

    Keyword Args:
        in_keys (NestedKey or list, optional): the observations. Defaults to ``["observation"]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_teleop.transforms import ObservationNoise
        >>> _ = torch.manual_seed(0)
        >>> out = ObservationNoise(0.01)(TensorDict(observation=torch.zeros(10000, 37), batch_size=[10000]))
        >>> round(out["observation"].std().item(), 3)
        0.01
    """

    def __init__(self, std: float, *, in_keys=None):
        std = check_float("std", std, 0.0)
        if in_keys is None:
            in_keys = ["observation"]
        super().__init__(in_keys=in_keys, out_keys=in_keys)
        self.std = std

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        if self.std == 0.0:
            return obs
        return obs + self.std * torch.randn_like(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # The first reading of an episode is as noisy as the others.
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self.in_keys:
            spec = observation_spec[key]
            if isinstance(spec, Bounded):
                observation_spec[key] = Unbounded(shape=spec.shape, dtype=spec.dtype, device=spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(std={self.std}, in_keys={self.in_keys})"


# ================================================================ link faults
class _LinkFaultTransform(LinkFault, Transform):
    """A :class:`LinkFault` that can also stand in a Compose as a transform.

    Its first use is as the ``fault`` argument of a link
    (``ObservationDelay(3, fault=PacketLoss(0.2))``, or of
    :class:`ActionDelay` for the uplink). Placed in a ``Compose`` (or a
    TransformedEnv stack) beside an ObservationDelay instead, it adds itself
    to that ObservationDelay's :attr:`~ObservationDelay.faults` (the nearest
    one before it, else the first after it): a shorthand for the downlink,
    kept for the robustness scenarios (``experiment.make_env``'s
    ``transforms_after``). The data pass through unchanged. It must be in
    place before the env's first reset (the queue's layout depends on it).
    """

    def _find_downlink(self) -> ObservationDelay | None:
        before = [t for t in preceding_transforms(self) if isinstance(t, ObservationDelay)]
        if before:
            return before[-1]
        # After this transform, in its Compose and the ones around it.
        node = self
        ref = node.__dict__.get("_container")
        while ref is not None:
            container = ref()
            if not isinstance(container, Compose):
                break
            idx = next(i for i, t in enumerate(container.transforms) if t is node)
            after = flatten_transforms(container.transforms[idx + 1:])
            found = [t for t in after if isinstance(t, ObservationDelay)]
            if found:
                return found[0]
            node, ref = container, container.__dict__.get("_container")
        return None

    def _attach(self, strict: bool) -> None:
        od = self._find_downlink()
        if od is None:
            if strict:
                raise RuntimeError(
                    f"{type(self).__name__} acts on the downlink of an ObservationDelay, but its env "
                    "has none: put it in the same Compose (or TransformedEnv stack) as an ObservationDelay, "
                    f"or pass it as ObservationDelay(..., fault={type(self).__name__}(...))."
                )
            return
        if any(f is self for f in od.faults):
            return
        try:
            od.faults = (*od.faults, self)
        except RuntimeError:
            if strict:
                raise RuntimeError(
                    f"{type(self).__name__} was added after its ObservationDelay's first reset; add it "
                    "when the env is built (or pass it as the ObservationDelay's fault=)."
                ) from None

    def set_container(self, container) -> None:
        super().set_container(container)
        self._attach(strict=False)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._attach(strict=True)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        # Specs are built before the ObservationDelay allocates its channel.
        self._attach(strict=False)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            f"{type(self).__name__} acts on the link of an ObservationDelay or ActionDelay inside an env; "
            "(the downlink or the uplink); it has nothing to do on a tensordict outside one (replay buffer, module)."
        )


class PacketLoss(_LinkFaultTransform):
    """Each packet of a link is lost with probability ``prob``, independently
    (Table VII: p = 0.2, 0.5, 0.8, 1.0 on the downlink); the receiving side
    holds the last packet it received. With ``prob=1`` nothing ever arrives,
    not even s_0.

    A :class:`LinkFault`: pass it as ``fault=`` of :class:`ObservationDelay`
    (telemetry) or :class:`ActionDelay` (commands); in a Compose beside an
    ObservationDelay it acts on that downlink (see :class:`_LinkFaultTransform`).
    Works with the link's own ``loss_prob`` (a packet is lost if either drops
    it), jitter and partial resets (the channel is per env).

    Args:
        prob (float): ``p``, in ``[0, 1]``.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl_teleop.envs import FreeFloatingEnv
        >>> from torchrl_teleop.transforms import ObservationDelay, PacketLoss
        >>> env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), ObservationDelay(3, fault=PacketLoss(1.0)))
        >>> td = env.rollout(10)
        >>> td["next", "downlink", "packets_lost"][:, -1, 0].tolist()  # s_0..s_10 all lost
        [11, 11]
        >>> bool((td["next", "observation"] == 0).all())
        True
        >>> # the same as a transform in the Compose (the robustness scenarios)
        >>> env = TransformedEnv(FreeFloatingEnv(seed=0), Compose(ObservationDelay(3), PacketLoss(1.0)))
        >>> env.transform[0].faults
        (PacketLoss(prob=1.0),)
    """

    def __init__(self, prob: float):
        super().__init__()
        self.prob = check_float("prob", prob, 0.0, 1.0)

    def drop_mask(self, send_time):
        if self.prob <= 0.0:
            return None
        if self.prob >= 1.0:
            return torch.ones(send_time.shape, dtype=torch.bool, device=send_time.device)
        return torch.rand(send_time.shape, device=send_time.device) < self.prob

    def __repr__(self) -> str:
        return f"{type(self).__name__}(prob={self.prob})"


class CommInterruption(_LinkFaultTransform):
    """Periodic blackouts of a link: the packets sent during the first
    ``duration`` steps of every ``period`` steps of an episode are lost
    (Table VIII: T0 = 20, T1 = 5, 10, 15, 20 on the downlink); the receiving
    side holds the last packet it received.

    The packet of step ``t`` (since the env's reset) is lost iff
    ``t % period < duration``. The blackout is on the sending side: with a
    downlink delay ``d_o`` the agent's view freezes from ``d_o`` steps after a
    blackout starts until ``d_o`` steps after it ends. ``duration == period``
    cuts the link for good. A :class:`LinkFault`, used as :class:`PacketLoss` is.

    Args:
        duration (int): ``T1``, in ``[0, period]``.
        period (int, optional): ``T0``, ``>= 1``. Defaults to 20.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.envs import FreeFloatingEnv
        >>> from torchrl_teleop.transforms import CommInterruption, ObservationDelay
        >>> env = TransformedEnv(FreeFloatingEnv(seed=0), ObservationDelay(0, fault=CommInterruption(2, period=5)))
        >>> td = env.rollout(9)
        >>> td["next", "observation_received"][:, 0].int().tolist()  # steps 1..9
        [0, 1, 1, 1, 0, 0, 1, 1, 1]
    """

    def __init__(self, duration: int, period: int = 20):
        super().__init__()
        self.period = check_int("period", period, 1)
        self.duration = check_int("duration", duration, 0, self.period)

    def drop_mask(self, send_time):
        if self.duration == 0:
            return None
        return (send_time % self.period) < self.duration

    def __repr__(self) -> str:
        return f"{type(self).__name__}(duration={self.duration}, period={self.period})"

