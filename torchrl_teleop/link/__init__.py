"""A teleoperation link over real sockets: robot, relay and ground agent in three processes.

- :mod:`~torchrl_teleop.link.packets`: the versioned, authenticated wire format
  (keyed BLAKE2b per datagram, per hop); malformed, forged, misrouted and
  replayed datagrams are dropped and counted.
- :mod:`~torchrl_teleop.link.keys`: the run's secret key (made per run, or read
  from a file or ``$TELEOP_LINK_KEY``), never sent on the wire.
- :mod:`~torchrl_teleop.link.model`: :class:`LinkConfig`, the link in the
  transforms' terms (``d_o``, ``d_a``, jitter in steps, loss, blackouts,
  reordering, duplicates, traces in ms), and its in-process twin.
- :mod:`~torchrl_teleop.link.relay`: the process that shapes each direction.
- :mod:`~torchrl_teleop.link.robot`: FreeFloating stepped on a wall clock,
  hold-last on the newest command, and a command watchdog (zero torque once the
  held command is ``LinkConfig.watchdog`` steps past due).
- :mod:`~torchrl_teleop.link.agent`: the augmented state (built by
  AugmentState itself), the policy, the commands and their latency.
- :mod:`~torchrl_teleop.link.launcher`: :func:`run_live`.
- :mod:`~torchrl_teleop.link.inprocess`: the in-process evaluation on the same
  initial states and link.

What "delayed by d steps" means on a wall clock. Control step ``t`` starts at
the tick ``tau_t = t0 + t * T`` (``T = 0.04 s * time_scale``). At ``tau_t`` the
robot sends ``s_t`` and applies the newest command that has arrived; the agent
takes the newest telemetry that has arrived, decides ``a_t`` and sends it. The
relay releases a packet delayed by ``n`` steps at ``send_time + (n - 1/2) T``:
half a step before the receiver's tick ``k + n`` (for a packet sent at tick
``k``), never before its tick ``k + n - 1``. So it is used at step ``k + n``,
as ObservationDelay delivers ``s_k`` and ActionDelay applies ``a_k`` at
``k + n``, with a margin of ``T / 2`` on both sides for the sender's and the
receiver's scheduling. A release at exactly ``send_time + n T`` would race the
receiver's tick. A command that leaves the agent more than ``T / 2`` after its
tick misses the robot's tick and the robot holds the previous command (a real
deadline miss, counted). ``d_o >= 1`` and ``d_a >= 1`` are required.

Example:
    >>> from torchrl_teleop.link import LinkConfig
    >>> link = LinkConfig.named("c-6")
    >>> [round(link.release_offset(n), 3) for n in (1, 3)]   # seconds after sending
    [0.02, 0.1]
"""

from .launcher import run_live, summarize_live
from .model import T_M, Direction, LinkConfig, in_process_transforms, load_trace, paired_draws

__all__ = ["T_M", "Direction", "LinkConfig", "in_process_transforms", "load_trace", "paired_draws", "run_live",
           "summarize_live"]
