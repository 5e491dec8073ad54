"""The obstacle layouts of the obstacle task, in plain Python (no torch).

The Gymnasium front end (``FreeFloating-v0``) resolves its ``obstacles`` argument here so
that ``gymnasium.make`` never imports torch; :data:`OBSTACLE_LAYOUTS` is the same table as
``torchrl_teleop.envs.OBSTACLE_LAYOUTS`` (``tests/envs/test_gym_registration.py`` checks it).
"""

from __future__ import annotations

#: Two solid spheres of radius 0.05 m near the target, as (dx, dy, dz, radius) relative to
#: it; see :class:`~torchrl_teleop.envs.FreeFloatingEnv` for what each layout tests.
OBSTACLE_LAYOUTS = {
    "side": ((-0.12, 0.0, 0.0, 0.05), (0.12, 0.0, 0.0, 0.05)),
    "beyond": ((-0.11, -0.09, 0.0, 0.05), (0.11, -0.09, 0.0, 0.05)),
}
DEFAULT_OBSTACLES = OBSTACLE_LAYOUTS["side"]


def resolve_obstacles(obstacles) -> tuple:
    """``obstacles`` as FreeFloatingEnv accepts it -> a tuple of (dx, dy, dz, radius).

    ``True`` is the ``"side"`` layout, ``False``/``None`` none, a string a layout name,
    anything else a sequence of 4-tuples.

    Example:
        >>> resolve_obstacles(True) == OBSTACLE_LAYOUTS["side"]
        True
        >>> resolve_obstacles(False)
        ()
    """
    if obstacles is True:
        return DEFAULT_OBSTACLES
    if obstacles is False or obstacles is None:
        return ()
    if isinstance(obstacles, str):
        if obstacles not in OBSTACLE_LAYOUTS:
            raise ValueError(f"obstacles={obstacles!r} is not a layout; allowed values: {list(OBSTACLE_LAYOUTS)}, "
                             "True, False or a sequence of (dx, dy, dz, radius)")
        return OBSTACLE_LAYOUTS[obstacles]
    try:
        return tuple(tuple(float(v) for v in o) for o in obstacles)
    except TypeError:
        raise ValueError(f"obstacles={obstacles!r} must be True, False, a layout name {list(OBSTACLE_LAYOUTS)} "
                         "or a sequence of (dx, dy, dz, radius)") from None
