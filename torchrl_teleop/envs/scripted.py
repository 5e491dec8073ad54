"""A scripted, delay-free reaching controller for FreeFloating.

It checks the robot's geometry without learning: a resolved-rate law on the
generalized Jacobian J_g = J_m - J_b H_b^-1 H_bm (Eq. 1-4), computed from
``mj_jacSite`` and ``mj_fullM``, followed by a velocity-tracking torque loop.
If it cannot capture targets across the whole target region within 250 steps,
the geometry is wrong, not the learner.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ._sim import FreeFloatingSim


def generalized_jacobian(sim: FreeFloatingSim, i: int = 0) -> np.ndarray:
    """Linear part (3, n_joints) of the generalized Jacobian of robot ``i``'s end effector."""
    m, d = sim.models[i], sim.datas[i]
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, sim.ee_site)
    jq = sim.joint_qvel
    if not sim.free:
        return jacp[:, jq]
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    base = np.arange(6)  # the free joint's dofs come first
    H_b = M[np.ix_(base, base)]
    H_bm = M[np.ix_(base, jq)]
    J_bm = -np.linalg.solve(H_b, H_bm)
    return jacp[:, jq] + jacp[:, base] @ J_bm


def scripted_action(sim: FreeFloatingSim, gain: float = 1.5, vmax: float = 0.25, kd: float = 3.0) -> np.ndarray:
    """One torque command per robot that drives the end effector towards its target."""
    act = np.zeros((sim.n, 3))
    for i in range(sim.n):
        d = sim.datas[i]
        err = sim.target_pos[i] - d.site_xpos[sim.ee_site]
        v = gain * err
        nv = np.linalg.norm(v)
        if nv > vmax:
            v *= vmax / nv
        J = generalized_jacobian(sim, i)[:2]
        qd_des = np.linalg.lstsq(J, v[:2], rcond=None)[0]
        act[i] = kd * (qd_des - d.qvel[sim.joint_qvel])
    return np.clip(act, sim.ctrl_low, sim.ctrl_high)
