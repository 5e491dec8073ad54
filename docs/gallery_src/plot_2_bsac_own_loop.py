"""
BSAC in your own training loop
==============================

The recipe ``recipes/bsac_freefloating.py`` (``make run``) trains BSAC with the library's
trainer. The pieces it wires together are ordinary TorchRL components, and this tutorial
puts them in a loop of its own: the FreeFloating robot behind a constant round-trip delay of
6 control steps, a collector, a replay buffer, :class:`~torchrl_teleop.objectives.BSACLoss`
and :class:`~torchrl_teleop.objectives.BSACUpdater`, then a seeded evaluation with
:func:`~torchrl_teleop.evaluation.evaluate`.

BSAC (Belief State Actor-Critic) trains an actor that reads the agent's information, the
augmented state ``x_t``, and twin critics that read the privileged *belief*: the true robot
state when the command acts. After training only the actor is kept, and it needs nothing
the agent does not have.

The sizes here are a demonstration's (a few hundred frames, small networks): the policy
will not capture the target yet. A shipped policy, trained for 70k env steps with the same
loss, is evaluated at the end for comparison.
"""

# %%
# The env
# -------
# :func:`~torchrl_teleop.env_factory.make_env` builds FreeFloating with the delay stack that
# an algorithm needs: for BSAC, ObservationDelay(3), ActionDelay(3) and AugmentState. The
# link is a :class:`~torchrl_teleop.env_factory.DelayConfig`: the round trip ``d = 6`` is
# split as ``d_o = d_a = 3``. Four robots are simulated as one batch.
import time

import matplotlib.pyplot as plt
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss, BSACUpdater

torch.manual_seed(0)
delay = DelayConfig(delay=6)
env = make_env("bsac", delay, num_envs=4, seed=0, env_kwargs={"max_episode_steps": 100})
spec = env.observation_spec
print("augmented state x_t:", spec["augmented"].shape, " belief:", spec["belief"].shape,
      " action:", env.action_spec.shape)

# %%
# Actor, critics, loss
# --------------------
# The actor reads ``"augmented"`` (a tanh-Gaussian policy on the action box); the critic
# ensemble reads ``"belief"`` and the action. ``BSACLoss`` takes BSAC's keys by default
# (``bsac_keys("sacas")``, ``bsac_keys("mapping")`` and ``bsac_keys("sac")`` give the
# baselines with the same loss). ``BSACUpdater`` is one gradient step of the actor, the
# critics and the entropy temperature, with the Polyak update of the target critics.
actor = make_actor("augmented", spec["augmented"].shape[-1], env.action_spec, hidden=(64, 64))
critic = make_critic(spec["belief"].shape[-1], env.action_spec.shape[-1], hidden=(64, 64))
loss = BSACLoss(actor, critic)
updater = BSACUpdater(loss, lr=1e-3)
print("the loss reads:", sorted(str(k) for k in loss.in_keys))

# %%
# The loop
# --------
# The replay buffer stores only the keys the loss reads (much smaller than a whole row).
# Each row is the training tuple of one robot step: the decision ``x_j`` that sent the
# applied command, the belief, the reward, the next decision, and the ``valid`` flag that
# masks the initial fill of the uplink. The first 200 frames are random actions.
frames_per_batch, total_frames, warmup = 100, 600, 200
rb = ReplayBuffer(storage=LazyTensorStorage(total_frames), batch_size=128)
collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total_frames,
                      init_random_frames=warmup, auto_register_policy_transforms=False)
history = []
t0 = time.perf_counter()
for batch in collector:
    rb.extend(batch.reshape(-1).select(*loss.in_keys))
    if len(rb) >= warmup:
        for _ in range(20):
            history.append(updater.update(rb.sample()))
collector.shutdown()
print(f"{total_frames} frames, {len(history)} updates in {time.perf_counter() - t0:.1f} s")
print("metrics of the last update:", {k: round(float(v), 3) for k, v in history[-1].items()})

# %%
# The losses over the updates: the critics' TD loss, the actor's loss and the entropy
# temperature ``alpha``, which the temperature loss tunes towards the target entropy.
fig, axes = plt.subplots(1, 3, figsize=(10, 3))
for ax, key in zip(axes, ("loss_qvalue", "loss_actor", "alpha")):
    ax.plot([float(m[key]) for m in history])
    ax.set_title(key)
    ax.set_xlabel("update")
fig.tight_layout()

# %%
# Evaluating it
# -------------
# :func:`~torchrl_teleop.evaluation.evaluate` runs one deterministic episode per robot of a
# seeded batch, under the same delay, and reports the success rate (capturing the target),
# the steps and the return. Seed 31337 is the held-out seed of the results
# (:data:`torchrl_teleop.scenarios.HELD_OUT_SEED`), never used in training. An episode
# runs to FreeFloating's own horizon, 250 steps (the training env above truncated at 100).
from torchrl_teleop.scenarios import HELD_OUT_SEED

ours = evaluate(actor, delay, "bsac", episodes=8, seed=HELD_OUT_SEED)
print({k: ours[k] for k in ("episodes", "success_rate", "steps_mean", "return_mean")})

# %%
# The shipped policy, trained by the recipe with the same loss for 70k env steps, on the
# same episodes:
from torchrl_teleop.policies import pretrained

shipped = pretrained.load("bsac_d6")
theirs = shipped.evaluate(episodes=8, seed=HELD_OUT_SEED)
print({k: theirs[k] for k in ("episodes", "success_rate", "steps_mean", "return_mean")})

fig, ax = plt.subplots(figsize=(5, 3))
ax.bar(["this tutorial\n(600 frames)", "shipped bsac_d6\n(70k frames)"],
       [ours["success_rate"], theirs["success_rate"]], color=["C1", "C0"])
ax.set_ylim(0, 1.05)
ax.set_ylabel("success rate, 8 held-out episodes")
fig.tight_layout()

# %%
# From here: ``make run`` trains the full recipe, :doc:`/own_loop` runs the same loop on a
# Gymnasium MuJoCo and a dm_control task, and :doc:`/algorithms` describes the baselines and
# the other losses (AD-SAC, VDPO).
