"""
The live link: a policy over real sockets
=========================================

Everywhere else in the library a delay is a ring buffer advanced in lock step, in one
process. :mod:`torchrl_teleop.link` runs the same control loop as three processes that talk
UDP on ``127.0.0.1``, on a wall clock of 0.04 s per control step:

- the **robot** steps FreeFloating at every tick, sends its telemetry and applies the newest
  command that has arrived (hold-last, and a watchdog that applies zero torque when the
  commands stop coming);
- the **relay** shapes both directions of the link: it releases a packet that the link
  model delays by ``n`` steps at ``send_time + (n - 1/2) T``, half a step before the tick
  at which the receiver uses it;
- the **ground agent** holds the newest telemetry, builds the augmented state with the
  library's own AugmentState, and sends the policy's command at every tick.

This tutorial runs the shipped BSAC policy over a live ``c-6`` link for two short
episodes, beside its *in-process twin*: the same initial states and the same link,
simulated by the delay transforms in one process. From a shell the same runs are::

    python recipes/teleop_live.py --policy bsac_d6 --link c-6 --episodes 20
    python recipes/teleop_live.py --policy bsac_d6 --link r-6 --episodes 50 --compare --json out.json

(see :doc:`/live_link` for every option).
"""

# %%
# The processes are started with the ``spawn`` method, which imports this script again in
# each of them (as ``__mp_main__``): the code that runs something stays under
# ``if __name__ == "__main__":``, so that only the script's own process runs it.
#
# One config for both
# -------------------
# :class:`~torchrl_teleop.link.LinkConfig` describes the link in the transforms' terms, in
# control steps: ``c-6`` is a downlink of 3 steps and an uplink of 3. The same object gives
# the relay its release times and the in-process evaluation its transforms.
import matplotlib.pyplot as plt
import numpy as np

from torchrl_teleop.link import LinkConfig, in_process_transforms, run_live
from torchrl_teleop.link.inprocess import in_process_evaluate

link = LinkConfig.named("c-6")
print("downlink:", link.downlink)
print("uplink:  ", link.uplink)
print("release offsets of a 1- and a 3-step packet [s]:", [round(link.release_offset(n), 3) for n in (1, 3)])
print("in process:", in_process_transforms(link))

# %%
# The in-process twin
# -------------------
# :func:`~torchrl_teleop.link.inprocess.in_process_evaluate` runs the policy on one batch of
# robots under those transforms, seeded as the live run seeds its episodes: episode ``i``
# starts from the initial state of robot ``i``.
EPISODES, MAX_STEPS, SEED = 2, 150, 0
if __name__ == "__main__":
    twin = in_process_evaluate("bsac_d6", link, episodes=EPISODES, seed=SEED, max_steps=MAX_STEPS)
    for ep in twin["per_episode"]:
        print(f"in process, episode {ep['episode']}: success {ep['success']}, {ep['steps']} steps")

# %%
# The live run
# ------------
# :func:`~torchrl_teleop.link.run_live` starts the three processes (with the ``spawn``
# method), hands them a fresh secret key for the
# packets' MACs, and runs the episodes on the wall clock. The link's random parts would
# replay the twin's draws (``paired``); ``c-6`` has none.
if __name__ == "__main__":
    live = run_live("bsac_d6", link, episodes=EPISODES, seed=SEED, max_steps=MAX_STEPS)
    for ep in live["per_episode"]:
        print(f"live,       episode {ep['episode']}: success {ep['success']}, {ep['steps']} steps, "
              f"{ep['on_model_steps']} ticks exactly as the link model says")

# %%
# What the link measured
# ----------------------
# Every packet carries its send time; the receiver stamps its arrival with the kernel's
# receive time. The one-way downlink delays are 3 steps (120 ms) less the relay's half-step
# margin: 100 ms. ``on_model_tick`` is the share of packets used at exactly the model's tick.
if __name__ == "__main__":
    for way in ("downlink", "uplink"):
        d = live[way]
        print(f"{way:8s} sent {d['sent']:4d}  delivered {d['delivered']:4d}  "
              f"measured p50 {d['measured_ms']['p50']:6.1f} ms  on the model's tick {d['on_model_tick']:.3f}")
    print("agent latency p50 / p99 [ms]:", round(live["agent_latency_ms"]["p50"], 2),
          round(live["agent_latency_ms"]["p99"], 2))

# %%
# The agent must send its command within half a step of its tick (``T / 2`` = 20 ms) for
# the robot to apply it on time; a later send is a real deadline miss, counted. The
# histogram shows how late after its tick the agent sent each command on this machine.
if __name__ == "__main__":
    late = np.asarray(live["agent_send_after_tick_values_ms"])
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.hist(late, bins=40, color="C0")
    ax.axvline(live["ticks_budget_ms"], color="C3", linestyle="--", label="budget T / 2")
    ax.set_xlabel("agent's send time after its tick [ms]")
    ax.set_ylabel("commands")
    ax.set_title(f"{late.size} commands over a live c-6 link")
    ax.legend()
    fig.tight_layout()

# %%
# Live and in process, episode by episode: on a link that the policy's window covers and
# whose every packet met its tick, the two are the same episode.
if __name__ == "__main__":
    fig, ax = plt.subplots(figsize=(5, 3))
    xs = np.arange(EPISODES)
    ax.bar(xs - 0.2, [ep["steps"] for ep in twin["per_episode"]], 0.4, label="in process")
    ax.bar(xs + 0.2, [ep["steps"] for ep in live["per_episode"]], 0.4, label="live")
    ax.set_xticks(xs, [f"episode {i}" for i in xs])
    ax.set_ylabel("steps to capture")
    ax.legend()
    fig.tight_layout()
