"""The delay scenarios by name, the one parser of ``c-d`` / ``r-d``.

- ``c-d``: a constant round trip of ``d`` control steps, ``d_o = d // 2`` on the
  downlink and ``d_a = d - d_o`` on the uplink (the paper's even split);
- ``r-d``: the same, plus a downlink jitter uniform in ``0..d/2`` steps
  (``d`` even, >= 2): ``d_o = d/2 + U{0..d/2}``.

Every script that takes a scenario name (the recipe's run folders, the evaluators,
the live link) reads it here.

    >>> from torchrl_teleop.scenarios import scenario, scenario_name
    >>> scenario("r-32")
    DelayConfig(delay=32, obs_delay=16, obs_jitter=16, action_jitter=0, initial='zeros', history=None, age_scale='link')
    >>> scenario_name(scenario("c-64"))
    'c-64'
    >>> scenario("x-3")
    Traceback (most recent call last):
    ...
    ValueError: scenario: 'x-3' is not a link; allowed forms: c-<d> (constant) or r-<d> (random, d even), e.g. c-6, r-32
"""

from __future__ import annotations

import re

__all__ = ["parse_scenario", "scenario", "scenario_name", "link_name"]

_NAME = re.compile(r"^([cr])-(\d+)$")


def parse_scenario(name: str, arg: str = "scenario") -> tuple[str, int]:
    """``("c" | "r", d)`` of a scenario name; ``arg`` names the argument in the error."""
    m = _NAME.match(name) if isinstance(name, str) else None
    if not m:
        raise ValueError(f"{arg}: {name!r} is not a link; allowed forms: c-<d> (constant) or r-<d> (random, "
                         "d even), e.g. c-6, r-32")
    kind, d = m.group(1), int(m.group(2))
    if kind == "r" and (d < 2 or d % 2):
        raise ValueError(f"{arg}: {name!r}: a random link r-d needs an even d >= 2 (d_a = d/2, d_o = d/2 + U{{0..d/2}})")
    return kind, d


def scenario(name: str, arg: str = "scenario"):
    """The :class:`~torchrl_teleop.env_factory.DelayConfig` of a scenario name."""
    from torchrl_teleop.env_factory import DelayConfig

    kind, d = parse_scenario(name, arg)
    return DelayConfig(d) if kind == "c" else DelayConfig(d, obs_jitter=d // 2)


def link_name(total: int, obs: int | None = None, obs_jitter: int = 0, action_jitter: int = 0,
              initial: str = "zeros") -> str:
    """``c-d`` / ``r-d`` when the link is one of the named scenarios, else a name that
    spells it out (``d6-o2-jo1-ja0``, ``-random`` for random initial commands)."""
    obs = total // 2 if obs is None else obs
    if obs == total // 2 and action_jitter == 0 and initial == "zeros":
        if obs_jitter == 0:
            return f"c-{total}"
        if obs_jitter == total // 2:
            return f"r-{total}"
    init = "" if initial == "zeros" else f"-{initial}"
    return f"d{total}-o{obs}-jo{obs_jitter}-ja{action_jitter}{init}"


def scenario_name(delay) -> str:
    """The name of a :class:`~torchrl_teleop.env_factory.DelayConfig`'s link (:func:`link_name`)."""
    return link_name(delay.delay, delay.obs_delay, delay.obs_jitter, delay.action_jitter, delay.initial)


# ---------------------------------------------------------------- the held-out seed
#: The seed of every held-out evaluation (the recipe's final evaluation, the evaluators'
#: default, the committed tables): never used in training or in choosing a policy.
HELD_OUT_SEED = 31337
__all__ += ["HELD_OUT_SEED"]
