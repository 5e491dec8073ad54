"""
Long links against the predictor
================================

At a round trip of 32 control steps (1.28 s at 0.04 s a step) the telemetry the agent holds
is 16 steps old and its command acts 16 steps later. Classical teleoperation answers with a
*predictive display*: a copy of the robot model is forward-simulated under the commands
still in flight, and the control law acts on the predicted state instead of the late one.

:class:`~torchrl_teleop.modules.controllers.PredictiveController` does exactly that, as a
TorchRL policy that reads the same augmented state as a learned policy. This tutorial puts
it beside the naive :class:`~torchrl_teleop.modules.controllers.DelayedJacobianController`
(the same reaching law on the late state) on FreeFloating at ``c-16`` and ``c-32``, then
gives the predictor a wrong model of the robot.
"""

# sphinx_gallery_thumbnail_number = 2

# %%
# The links
# ---------
# :func:`~torchrl_teleop.scenarios.scenario` parses the named links: ``c-d`` is a constant
# round trip of ``d`` steps split evenly between the downlink and the uplink.
import matplotlib.pyplot as plt
import numpy as np
import torch

from torchrl_teleop.env_factory import make_env
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.modules.controllers import (
    PREDICTIVE_GAINS,
    DelayedJacobianController,
    JacobianLaw,
    PredictiveController,
    RobotModel,
)
from torchrl_teleop.scenarios import HELD_OUT_SEED, scenario

links = {name: scenario(name) for name in ("c-16", "c-32")}
for name, delay in links.items():
    print(name, delay)

# %%
# Two controllers, one law
# ------------------------
# Both use the generalized-Jacobian reaching law with the predictor's tuned gains
# (:data:`~torchrl_teleop.modules.controllers.PREDICTIVE_GAINS`, tuned on training seeds,
# one set for every delay). The naive one reads the held observation as if it were the
# present; the predictor first rebuilds MuJoCo's state from it and simulates the commands
# in flight on a nominal model of the robot (60 kg base, intact joints).
law = JacobianLaw(**PREDICTIVE_GAINS)
print(law)


def controllers(delay, model=None):
    return {
        "delayed Jacobian (naive)": DelayedJacobianController(law=law),
        "predictive": PredictiveController(delay, law=law, model=model),
    }


# %%
# Evaluating on held-out episodes
# -------------------------------
# Eight seeded episodes per controller and link, one batch of robots each, under the
# environment's 250-step horizon (``"bsac"``: the env carries the augmented state that both
# controllers read).
EPISODES = 8
results = {}
for name, delay in links.items():
    for label, ctrl in controllers(delay).items():
        res = evaluate(ctrl, delay, "bsac", episodes=EPISODES, seed=HELD_OUT_SEED)
        results[name, label] = res
        print(f"{name:5s} {label:26s} success {res['success_rate']:.2f}  steps {res['steps_mean']:6.1f}")

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 3.2))
width = 0.38
for i, label in enumerate(controllers(links["c-16"])):
    xs = np.arange(len(links)) + (i - 0.5) * width
    ax0.bar(xs, [results[n, label]["success_rate"] for n in links], width, label=label)
    ax1.bar(xs, [results[n, label]["steps_mean"] for n in links], width, label=label)
for ax, title in ((ax0, "success rate"), (ax1, "mean steps (250 = no capture)")):
    ax.set_xticks(range(len(links)), list(links))
    ax.set_title(title)
ax0.set_ylim(0, 1.05)
ax1.legend(loc="lower right", fontsize=8)
fig.suptitle(f"{EPISODES} held-out episodes (seed {HELD_OUT_SEED})")
fig.tight_layout()

# %%
# The episodes at c-32
# --------------------
# The distance from the end effector to the target (``("next", "distance")``) along the
# same eight held-out episodes, each curve cut where its episode ends (a capture at 0.05 m,
# or the 250-step horizon). For the first 32 steps nothing moves: the first telemetry
# arrives after 16 steps, and the first command acts 16 steps after that. From there the
# predictor's curves go straight down; the naive controller, acting on a state 16 steps
# old whose consequences it sees 32 steps late, overshoots, and in two episodes swings the
# arm away from the target for the rest of the horizon.
delay = links["c-32"]
fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
for ax, (label, ctrl) in zip(axes, controllers(delay).items()):
    env = make_env("bsac", delay, num_envs=EPISODES, seed=HELD_OUT_SEED)
    torch.manual_seed(HELD_OUT_SEED)
    td = env.rollout(250, ctrl, break_when_any_done=False)
    env.close()
    distance = td["next", "distance"].squeeze(-1).clone()  # (episodes, steps)
    done = td["next", "done"].squeeze(-1)
    ends = torch.where(done.any(1), done.float().argmax(1), torch.full((EPISODES,), 249))
    distance[torch.arange(distance.shape[1]) > ends.unsqueeze(1)] = float("nan")  # after the episode
    captured = int((td["next", "success"].squeeze(-1) & (torch.arange(250) <= ends.unsqueeze(1))).any(1).sum())
    ax.plot(distance.T, linewidth=1)
    ax.axhline(0.05, color="grey", linestyle=":")
    ax.set_title(f"{label}: {captured} of {EPISODES} captured")
    ax.set_xlabel("control step")
axes[0].set_ylabel("distance to target [m]")
fig.tight_layout()

# %%
# When the model is wrong
# -----------------------
# The predictor is only as good as its copy of the robot. A wrong base mass
# (``RobotModel(base_mass=30.0)`` for the real 60 kg base) changes the momentum exchange
# between the arm and the base that it predicts; a joint that fails (zero torque during 15
# of every 20 steps, :class:`~torchrl_teleop.transforms.PeriodicJointFailure` on the robot
# side of the link) makes the real arm stop where the intact model keeps moving it.
from torchrl_teleop.transforms import PeriodicJointFailure

rows = []
for name, delay in links.items():
    res = evaluate(PredictiveController(delay, law=law, model=RobotModel(base_mass=30.0)), delay, "bsac",
                   episodes=EPISODES, seed=HELD_OUT_SEED)
    rows.append((name, "predictive, 30 kg model of a 60 kg base", res))
    for label, ctrl in controllers(delay).items():
        res = evaluate(ctrl, delay, "bsac", episodes=EPISODES, seed=HELD_OUT_SEED,
                       transforms_before=(PeriodicJointFailure(15, period=20, joints=[1]),))
        rows.append((name, f"{label}, joint 2 failing", res))
for name, label, res in rows:
    print(f"{name:5s} {label:42s} success {res['success_rate']:.2f}  steps {res['steps_mean']:6.1f}")

# %%
# The mass error costs the predictor almost nothing on these episodes. The failing joint
# costs both controllers: the naive one was already aiming at the past, and the predictor's
# intact-joint model now predicts motion that the failed joint never makes.
#
# Where a learned policy wins and where the predictor does (blackouts, lost telemetry,
# failing joints, mismatched models at d = 32 to 64) is measured in the repository's
# ``results/classical`` and ``results/long_delay`` folders.
