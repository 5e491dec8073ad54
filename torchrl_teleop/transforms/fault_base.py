"""The per-env step clock and the joint-failure base that the fault transforms
share: the link-side failures of :mod:`torchrl_teleop.transforms.faults` and the
robot-side faults of :mod:`torchrl_teleop.envs.faults` build on them.

- :class:`ClockMixin`: a per-env step counter in the tensordict (0 at reset),
  kept through partial resets, for transforms that follow a schedule;
- :class:`JointFailureBase`: zeroes the torque of failed joints in the command
  the robot executes (an inverse transform on the action);
- :func:`reset_ids`: the flat indices of the envs a reset touches.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs.transforms import Transform

from torchrl_teleop._checks import check_joints
from torchrl_teleop._compat import get_reset

__all__ = ["ClockMixin", "JointFailureBase", "reset_ids", "INT64_MAX"]

INT64_MAX = torch.iinfo(torch.int64).max


def reset_ids(transform: Transform, tensordict: TensorDictBase | None, batch_size) -> list | None:
    """The flat indices of the envs being reset, or None for all of them."""
    if tensordict is None:
        return None
    reset_keys = transform.parent.reset_keys if transform.parent is not None else ["_reset"]
    key = reset_keys[0]
    if tensordict.get(key, None) is None:
        return None
    reset = get_reset(key, tensordict).reshape(-1)
    if bool(reset.all()):
        return None
    return reset.nonzero().squeeze(-1).tolist()


class ClockMixin:
    """A per-env step counter in the tensordict: 0 at reset, t at the root of
    row t, t + 1 in its ``"next"`` (as torchrl's StepCounter). Robot step t of
    an env is the t-th step since that env's last reset."""

    clock_key: tuple | str

    def _clock_reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> torch.Tensor:
        B = tensordict_reset.batch_size
        zeros = torch.zeros((*B, 1), dtype=torch.int64, device=tensordict_reset.device)
        old = tensordict.get(self.clock_key, None) if tensordict is not None else None
        reset = None
        if tensordict is not None and old is not None:
            key = self.parent.reset_keys[0] if self.parent is not None else "_reset"
            if tensordict.get(key, None) is not None:
                reset = get_reset(key, tensordict).reshape(*B, 1)
        # Envs that are not reset keep their count (partial resets).
        clock = zeros if reset is None else torch.where(reset, zeros, old.reshape(*B, 1))
        tensordict_reset.set(self.clock_key, clock)
        return clock

    def _clock(self, tensordict: TensorDictBase) -> torch.Tensor:
        clock = tensordict.get(self.clock_key, None)
        if clock is None:
            raise KeyError(
                f"{type(self).__name__} needs the per-env step counter {self.clock_key!r} in the "
                "tensordict (written at reset and at every step when the transform is in an env); "
                "it is missing: reset the env before stepping, or set it when applying the transform "
                "outside an env."
            )
        return clock

    def _clock_spec(self, observation_spec: Composite) -> None:
        B = observation_spec.shape
        observation_spec[self.clock_key] = Bounded(
            low=0, high=INT64_MAX, shape=(*B, 1), dtype=torch.int64, device=observation_spec.device
        )


class JointFailureBase(Transform):
    """Zeroes the torque of failed joints in the command the robot executes.

    The failure is an inverse transform on the action: placed before
    ActionDelay in the Compose, its inverse runs after ActionDelay's and so
    acts on the command that arrived at the robot (``"applied_action"`` stays
    the command as received; ``"joint_failed"`` says which joints ignored it).
    """

    def __init__(self, joints, *, action_key="action", failed_key="joint_failed"):
        joints = check_joints(joints)
        action_key = unravel_key(action_key)
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.joints = joints
        self.action_key = action_key
        self.failed_key = None if failed_key is None else unravel_key(failed_key)

    def _joint_mask(self, action: torch.Tensor) -> torch.Tensor:
        n = action.shape[-1]
        if self.joints is None:
            return torch.ones(n, dtype=torch.bool, device=action.device)
        bad = [j for j in self.joints if j >= n]
        if bad:
            raise ValueError(
                f"joints={list(self.joints)} names joints {bad} but the action has {n} joints "
                f"(allowed indices 0..{n - 1})"
            )
        mask = torch.zeros(n, dtype=torch.bool, device=action.device)
        mask[list(self.joints)] = True
        return mask

    def _failed(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        failed = self._failed(tensordict, action) & self._joint_mask(action)
        tensordict.set(self.action_key, action.masked_fill(failed, 0.0))
        if self.failed_key is not None:
            # ``tensordict`` is the inverse's copy: it reaches this transform's
            # _step, not the collected row.
            tensordict.set(self.failed_key, failed)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.failed_key is not None:
            failed = tensordict.get(self.failed_key, None)
            if failed is None:
                failed = torch.zeros(self._action_shape(next_tensordict), dtype=torch.bool, device=next_tensordict.device)
            next_tensordict.set(self.failed_key, failed.clone())
        return next_tensordict

    def _action_shape(self, td: TensorDictBase):
        return self.parent.full_action_spec[self.action_key].shape

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.failed_key is not None:
            shape = self._action_shape(tensordict_reset)
            tensordict_reset.set(self.failed_key, torch.zeros(shape, dtype=torch.bool, device=tensordict_reset.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.failed_key is not None:
            spec = self.parent.full_action_spec[self.action_key]
            self._joint_mask(spec.zero())  # bad joint indices fail when the env is built
            observation_spec[self.failed_key] = Categorical(
                2, shape=spec.shape, dtype=torch.bool, device=observation_spec.device
            )
        return observation_spec
