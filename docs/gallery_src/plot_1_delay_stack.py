"""
Composing the delay stack on a Gymnasium env
============================================

A teleoperation link delays both directions: the robot's telemetry reaches the ground agent
late (the *downlink*), and the agent's commands reach the robot late (the *uplink*). The
library models each direction as an ordinary TorchRL transform:

- :class:`~torchrl_teleop.transforms.ObservationDelay`: the downlink. The state ``s_k`` sent
  at step ``k`` arrives at ``k + d_o + e_k`` (``e_k`` the jitter); the agent holds the newest
  one that has arrived.
- :class:`~torchrl_teleop.transforms.ActionDelay`: the uplink. The command ``a_k`` acts on
  the robot from ``k + d_a + e_k``; the robot holds the newest one.
- :class:`~torchrl_teleop.transforms.AugmentState`: the information state
  ``x_t = (o_t, a_{t-K}..a_{t-1}, age)`` that a policy under delay reads.

They work on any TorchRL env. This tutorial puts them on Gymnasium's ``Pendulum-v1``
through torchrl's :class:`~torchrl.envs.GymEnv`, rolls it out and looks at what each key
holds.
"""

# %%
# Building the env
# ----------------
# The order is fixed: the downlink, then the uplink, then the augmented state (a wrong order
# raises a ValueError when the env is built). Here the downlink delays by 2 steps plus a
# uniform jitter of 0 or 1 step, the uplink by 2 steps.
import matplotlib.pyplot as plt
import torch
from torchrl.envs import Compose, GymEnv, TransformedEnv

from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

torch.manual_seed(0)
env = TransformedEnv(
    GymEnv("Pendulum-v1"),
    Compose(ObservationDelay(2, jitter=1), ActionDelay(2), AugmentState()),
)
env.set_seed(0)
print(sorted(str(k) for k in env.observation_spec.keys(True, True)))

# %%
# The augmented state's history ``K`` defaults to ``d_o + xi_o + d_a + xi_a = 2 + 1 + 2 = 5``
# commands, so ``x_t`` has 3 observation values, 5 one-dimensional commands and the age
# feature:
aug = env.transform[-1]
print("K =", aug.history, " width of x_t =", env.observation_spec["augmented"].shape[-1])

# %%
# A rollout
# ---------
# A random policy for 60 steps. Each row holds what the agent has when it decides
# (``"observation"``: the held telemetry, ``"observation_age"``: how old it is) and, in
# ``"next"``, what the robot step produced, including the command that actually acted
# (``"applied_action"``) and the augmented state of the decision that sent it
# (``"decision_augmented"``): the training tuple of that robot step.
td = env.rollout(60)
print(td)

# %%
# The held observation is the true state of a few steps ago. ``"belief"`` is the true
# current state (privileged: a critic may read it during training, a policy may not). The
# age says how many steps old the held state is: 2 or 3 here, and ``t + 1`` before anything
# has arrived.
age = td["observation_age"].squeeze(-1)
print("ages of the first 10 steps:", age[:10].tolist())

# %%
# Plotting the link
# -----------------
# The pendulum's observation is ``(cos(angle), sin(angle), angular velocity)``. The held
# (delayed) ``cos(angle)`` follows the true one a few steps late, and holds while no newer
# packet arrives. Below, the command the policy sent and the one the robot applied: the same
# sequence, two steps later.
true_cos = td["belief"][:, 0]
held_cos = td["observation"][:, 0].clone()
held_cos[age > torch.arange(len(age))] = float("nan")  # nothing has arrived yet

fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
ax0.plot(true_cos, label="true state (belief)")
ax0.step(range(len(held_cos)), held_cos, where="post", label="held telemetry")
ax0.set_ylabel("cos(angle)")
ax0.legend(loc="upper right")
ax1.step(range(len(age)), age, where="post", color="C2")
ax1.set_ylabel("age z_t [steps]")
ax2.step(range(len(td)), td["action"].squeeze(-1), where="post", label="sent a_t")
ax2.step(range(len(td)), td["next", "applied_action"].squeeze(-1), where="post", label="applied u_t",
         linestyle="--")
ax2.set_ylabel("torque")
ax2.set_xlabel("control step t")
ax2.legend(loc="upper right")
fig.suptitle("Pendulum-v1 behind a 2 + jitter 1 step downlink and a 2 step uplink")
fig.tight_layout()

# %%
# The command sent at ``t`` acts at ``t + 2``: the applied sequence is the sent one, shifted.
# Before that the robot holds the initial command (zeros), and those rows are flagged so a
# loss can mask them:
sent, applied = td["action"].squeeze(-1), td["next", "applied_action"].squeeze(-1)
print("applied[t] == sent[t - 2]:", torch.equal(applied[2:], sent[:-2]))
print("valid rows:", td["next", "applied_valid"].squeeze(-1)[:5].tolist())

# %%
# Faults on the link
# ------------------
# A link fault is a ``fault`` argument of its direction; here 30 % of the telemetry packets
# are lost. The downlink counts what it received, what came late and what was lost, per env,
# since its last reset.
from torchrl_teleop.transforms import PacketLoss

lossy = TransformedEnv(
    GymEnv("Pendulum-v1"),
    Compose(ObservationDelay(2, fault=PacketLoss(0.3)), ActionDelay(2), AugmentState()),
)
lossy.set_seed(0)
last = lossy.rollout(100)[-1]["next", "downlink"]
print({k: int(v) for k, v in last.items()})

# %%
# Every key these transforms write is described in :doc:`/keys`; :doc:`/own_loop` trains BSAC
# on such an env, as does the next tutorial.
