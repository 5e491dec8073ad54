"""Envs, the delay stack and a reference delay model shared by the delay-transform tests.

Module-level functions so that ParallelEnv (spawn) can pickle the factories (the env layouts
themselves are in _transform_base.py).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase

from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay


class StepIndexEnv(EnvBase):
    """A batched env whose observation is the step index of the episode.

    ``observation`` (float, ``(*B, 1)``) is t; the reward of a step is the
    first component of the command the env received, so a row tells which
    command was applied. Env ``i`` terminates after ``max_steps[i]`` steps,
    so envs of a batch end at different times (partial resets).
    """

    def __init__(self, batch_size=(), max_steps=10_000, action_dim: int = 1, offset: float = 0.0):
        super().__init__(batch_size=torch.Size(batch_size))
        B = self.batch_size
        self.offset = offset
        ms = torch.as_tensor(max_steps, dtype=torch.int64).expand(B).clone()
        self.register_buffer("max_steps", ms)
        self.register_buffer("count", torch.zeros(B, dtype=torch.int64))
        self.observation_spec = Composite(
            observation=Unbounded((*B, 1), dtype=torch.float32), shape=B
        )
        self.action_spec = Bounded(-1e6, 1e6, (*B, action_dim), dtype=torch.float32)
        self.reward_spec = Unbounded((*B, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, (*B, 1), dtype=torch.bool),
            terminated=Categorical(2, (*B, 1), dtype=torch.bool),
            truncated=Categorical(2, (*B, 1), dtype=torch.bool),
            shape=B,
        )

    def _obs(self):
        return (self.count.to(torch.float32) + self.offset).unsqueeze(-1)

    def _reset(self, tensordict=None, **kwargs):
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.count.zero_()
        else:
            self.count.masked_fill_(reset.reshape(self.batch_size), 0)
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(
            observation=self._obs(), done=done, terminated=done.clone(), truncated=done.clone(),
            batch_size=self.batch_size,
        )

    def _step(self, tensordict):
        action = tensordict.get("action")
        self.count += 1
        term = (self.count >= self.max_steps).unsqueeze(-1)
        return TensorDict(
            observation=self._obs(),
            reward=action[..., :1].clone(),
            done=term.clone(),
            terminated=term,
            truncated=torch.zeros_like(term),
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        return seed


class LinearEnv(EnvBase):
    """A deterministic 2-d linear system driven by the applied command.

    ``s' = A s + b u``, ``s_0 = (1, -0.5)`` (never exactly zero, so a held
    observation of zeros means "nothing received yet"), reward ``-|s|^2``.
    """

    A = torch.tensor([[0.9, 0.2], [-0.3, 0.95]])
    b = torch.tensor([0.5, 1.0])

    def __init__(self, batch_size=()):
        super().__init__(batch_size=torch.Size(batch_size))
        B = self.batch_size
        self.observation_spec = Composite(observation=Unbounded((*B, 2), dtype=torch.float32), shape=B)
        self.action_spec = Bounded(-1.0, 1.0, (*B, 1), dtype=torch.float32)
        self.reward_spec = Unbounded((*B, 1), dtype=torch.float32)
        self.register_buffer("s", torch.zeros((*B, 2)))

    def _reset(self, tensordict=None, **kwargs):
        self.s = torch.tensor([1.0, -0.5]).expand(*self.batch_size, 2).clone()
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(observation=self.s.clone(), done=done, terminated=done.clone(),
                          batch_size=self.batch_size)

    def _step(self, tensordict):
        u = tensordict.get("action")
        self.s = self.s @ self.A.T + u * self.b
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(observation=self.s.clone(), reward=-(self.s**2).sum(-1, keepdim=True),
                          done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _set_seed(self, seed):
        return seed


# ------------------------------------------------------------------ factories
def delay_stack(d_o=2, xi_o=1, d_a=1, xi_a=1, initial="zeros", history=None):
    return Compose(
        ObservationDelay(d_o, jitter=xi_o),
        ActionDelay(d_a, jitter=xi_a, initial=initial),
        AugmentState(history),
    )


# -------------------------------------------------------- reference delay model
def reference_link(extra, delay: int, steps: int):
    """The delay model written out per packet, for one env and one link.

    Packet k (sent at k) arrives at ``k + delay + extra[k]``. Returns, for each
    step ``t < steps``: the send step of the held packet (-1 before any),
    whether a packet was taken at t, and the number of late packets so far.
    """
    held, late = -1, 0
    out = []
    for t in range(steps):
        arrived = [k for k in range(t + 1) if k + delay + extra[k] == t]
        got = False
        if arrived:
            newest = max(arrived)
            if newest > held:
                held, got = newest, True
                late += len(arrived) - 1
            else:
                late += len(arrived)
        out.append((held, got, late))
    return out


def reference_uplink(extra, delay: int, steps: int):
    """Issue step j of the command the robot applies at each step (j < 0: the
    initial command c_j) and the running count of late commands.

    Command j (j >= 0) arrives at ``j + delay + extra[j]``; the initial
    commands c_{-delay}..c_{-1} arrive at ``j + delay``; c_{-delay-1} is held
    before anything arrives.
    """
    arrivals = {j: j + delay for j in range(-delay, 0)}
    arrivals.update({j: j + delay + extra[j] for j in range(steps)})
    held, late, out = -delay - 1, 0, []
    for t in range(steps):
        arrived = [j for j, a in arrivals.items() if a == t]
        if arrived:
            newest = max(arrived)
            n_real = sum(j >= 0 for j in arrived)
            if newest > held:
                held = newest
                late += n_real - (newest >= 0)
            else:
                late += n_real
        out.append((held, late))
    return out
