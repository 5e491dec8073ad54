"""The robustness suite: the paper's fault scenarios (Section IV-C and IV-D, Tables III-X,
Fig. 7 and 9) as cases, each a parameter value and the keyword arguments of
:func:`torchrl_teleop.evaluation.evaluate` that build its faults (fresh transforms on every
call), around the link of the policy under test.

Example:
    >>> from torchrl_teleop.env_factory import DelayConfig
    >>> from torchrl_teleop.transforms.fault_suite import robustness_scenarios
    >>> suite = robustness_scenarios(DelayConfig(delay=6), obs_delays=[1, 3])
    >>> s = suite["packet_loss"]
    >>> s.table, [c.label for c in s.cases]
    ('VII', ['0.2', '0.5', '0.8', '1.0'])
    >>> s.cases[0].build(DelayConfig(delay=6))
    {'transforms_after': [PacketLoss(prob=0.2)]}
    >>> [c.label for c in suite["obs_delay"].cases if c.nominal]
    ['3']
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.envs import OBSTACLE_LAYOUTS, BaseMass, BaseMassDecay
from torchrl_teleop.transforms.faults import (
    ActionNoise,
    CommInterruption,
    ObservationNoise,
    PacketLoss,
    PeriodicJointFailure,
    RandomJointFailure,
)

__all__ = ["FaultCase", "FaultScenario", "robustness_scenarios"]


@dataclass
class FaultCase:
    """One evaluation: a parameter value of a scenario and how to build its faults."""

    label: str
    value: float | str
    build: Callable[[DelayConfig], dict]  # -> evaluate() keyword arguments (fresh transforms)
    nominal: bool = False  # the nominal configuration (shared between tables)


@dataclass
class FaultScenario:
    """A scenario of the suite: one table of the paper and its cases."""

    name: str
    table: str  # "III".."X", or the figure it relates to
    title: str
    param: str  # what the parameter is, with its unit
    cases: list[FaultCase] = field(default_factory=list)
    note: str = ""


def robustness_scenarios(delay: DelayConfig, obs_delays: list[int]) -> dict[str, FaultScenario]:
    """Every scenario of the suite, in the paper's order, for a policy trained under
    ``delay``; ``obs_delays``: the splits d_o of the ``obs_delay`` scenario (the round trip
    kept)."""
    Case, Scenario = FaultCase, FaultScenario
    out = {}

    s = Scenario("base_mass", "III", "Varying mass of the base", "base mass (kg), inertia scaled alike")
    for m in (30, 45, 60, 75, 90):
        s.cases.append(Case(str(m), m, (lambda d, m=m: {"transforms_before": [BaseMass(float(m))]}), nominal=m == 60))
    out[s.name] = s

    s = Scenario("periodic_joint_failure", "IV", "Periodic joint failure (zero torque T1 of every T0 = 20 steps)",
                 "faulty joint(s), T1 (steps)")
    for joints, name in (([0], "joint 1"), ([1], "joint 2"), ([2], "joint 3"), (None, "joints 1,2,3")):
        for t1 in (5, 10, 15):
            s.cases.append(Case(f"{name}, T1={t1}", t1, (
                lambda d, j=joints, t1=t1: {"transforms_before": [PeriodicJointFailure(t1, period=20, joints=j)]})))
    out[s.name] = s

    s = Scenario("random_joint_failure", "V", "Random joint failure (each joint fails with probability q per step)", "q")
    for q in (0.2, 0.5, 0.8):
        s.cases.append(Case(str(q), q, (lambda d, q=q: {"transforms_before": [RandomJointFailure(q)]})))
    out[s.name] = s

    s = Scenario("observation_noise", "VI", "Noisy observed data (Gaussian N(0, delta^2) on the telemetry, robot side)",
                 "delta")
    for dl in (0, 0.005, 0.01, 0.015, 0.02, 0.025):
        s.cases.append(Case(str(dl), dl, (lambda d, dl=dl: {"transforms_before": [ObservationNoise(dl)]}), nominal=dl == 0))
    out[s.name] = s

    s = Scenario("packet_loss", "VII", "Packet loss on the downlink (the agent holds the last observation)", "p")
    for p in (0.2, 0.5, 0.8, 1.0):
        s.cases.append(Case(str(p), p, (lambda d, p=p: {"transforms_after": [PacketLoss(p)]})))
    out[s.name] = s

    s = Scenario("interruption", "VIII", "Communication interruptions (downlink blackout T1 of every T0 = 20 steps)",
                 "T1 (steps)")
    for t1 in (5, 10, 15, 20):
        s.cases.append(Case(str(t1), t1, (lambda d, t1=t1: {"transforms_after": [CommInterruption(t1, period=20)]})))
    out[s.name] = s

    s = Scenario("action_noise", "IX", "Noisy action data (Gaussian N(0, delta^2) on the executed torque, clipped)",
                 "delta (N m)")
    for dl in (0, 0.1, 0.2, 0.3, 0.4, 0.5):
        s.cases.append(Case(str(dl), dl, (lambda d, dl=dl: {"transforms_before": [ActionNoise(dl)]}), nominal=dl == 0))
    out[s.name] = s

    s = Scenario("mass_decay", "X", "Gradual base mass reduction (m % of the current mass every 10 steps)", "m (%)")
    for m in (2, 4, 6):
        s.cases.append(Case(str(m), m, (lambda d, m=m: {"transforms_before": [BaseMassDecay(float(m), every=10)]})))
    out[s.name] = s

    s = Scenario("obstacles", "Fig. 9", "Obstacle task, direct transfer (two spheres near the target)", "layout",
                 note="Fig. 9 shows the direct transfer failing; the paper gives no number. Retraining with the "
                      "collision penalty (Fig. 10) is a training run, not an evaluation.")
    for layout in OBSTACLE_LAYOUTS:
        s.cases.append(Case(layout, layout, (lambda d, layout=layout: {"env_kwargs": {"obstacles": layout}})))
    out[s.name] = s

    s = Scenario("obs_delay", "Fig. 7 (related)",
                 f"Evaluation of the policy trained with d_o={delay.obs_delay} under other splits d_o + d_a = {delay.delay}",
                 "d_o (steps)",
                 note=f"Not Fig. 7: Fig. 7 trains one policy per split (returns ~75 for every d_o); this evaluates the "
                      f"single policy trained with d_o={delay.obs_delay}, d_a={delay.action_delay} under each split.")
    for do in obs_delays:
        s.cases.append(Case(str(do), do, (lambda d, do=do: {"delay": DelayConfig(**{**vars(d), "obs_delay": do})}),
                            nominal=do == delay.obs_delay))
    out[s.name] = s
    return out
