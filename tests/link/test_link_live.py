"""Live runs: three processes on loopback, on a wall clock.

Robust on a loaded machine: nothing here asserts a speed; the timeouts are
generous and the margins (half a control step) are the link's own.
"""

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_teleop.link import LinkConfig, run_live
from torchrl_teleop.link.inprocess import in_process_env

ROOT = Path(__file__).resolve().parents[2]


def test_live_episode_applies_the_in_process_commands():
    """A few seconds of the shipped c-6 policy over a live constant link: the
    commands the robot applied are those of the in-process stack, step by step,
    for as long as every packet was used at the model's tick.

    A host that runs behind (a process or the relay waking more than half a step
    late) makes a packet miss its tick; from there the live episode may part from
    the in-process one. The logs say where (``on_model_steps``, from the packets'
    ticks alone, not from the commands), so the comparison covers exactly the
    ticks the link kept; a run whose prefix is too short to say much is run again.
    """
    from torchrl_teleop.policies import pretrained

    # Four times slower than real time: a margin of 80 ms for the processes' scheduling.
    link = LinkConfig.named("c-6", time_scale=4.0)
    steps, seed = 50, 0
    env = in_process_env(link, 1, seed, history=6)
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, pretrained.load("bsac_d6").actor, break_when_any_done=False)
    ref_all = td["next", "applied_action"][0].numpy()
    tries = []
    for _ in range(3):
        res = run_live("bsac_d6", link, episodes=1, seed=seed, max_steps=steps, record=True, timeout_s=300)
        robot = res["episodes_log"]["robot"][0]
        live = np.array(robot["applied"])
        kept = res["per_episode"][0]["on_model_steps"]
        tries.append(kept)
        if kept >= 20:
            break
    else:
        pytest.fail(f"the host missed the link's ticks early in every run (ticks kept: {tries})")
    assert len(live) >= 30
    ref = ref_all[: len(live)]
    same = np.isclose(live, ref, rtol=0, atol=1e-6).all(-1)
    assert same[:kept].all(), (kept, np.flatnonzero(~same))
    assert not live[:3].any()  # the initial command (zeros) until a_0 arrives at step d_a = 3
    assert live[3:kept].any(-1).all()  # a_0, a_1, ... applied from step 3 on (the policy's, not zeros)
    for name in ("downlink", "uplink"):
        d = res[name]
        assert d["dropped_bad"]["at_relay"] == {} and d["lost"] == 0
        assert d["delivered"] + d["late"] + d["expired"] <= d["sent"]
        assert d["on_model_tick"] >= 0.9  # the tick the transforms say (a loaded host may miss a few)
        assert d["configured_steps"]["p50"] == 3
    # One latency per decision. The agent decides at every tick until the robot's END reaches it,
    # so a host that runs behind may leave it a tick short of the robot at the end; it must have
    # decided at least every command the robot held on the model's tick (a_k at tick k + d_a).
    agent = {r["episode"]: r for r in res["episodes_log"]["agent"]}[0]
    assert res["agent_latency_ms"]["n"] == agent["decisions"] == agent["commands_sent"]
    assert kept - 3 <= agent["decisions"] <= len(live) + 20


def test_on_model_steps_follows_what_each_side_held():
    """The prefix ends at the first tick where a side held other than the model
    says; a lost packet (model ``None``) and a late one that a newer packet hides
    anyway end nothing."""
    from torchrl_teleop.link.launcher import on_model_steps

    ticks = 30
    up = {k: 3 + k % 2 for k in range(ticks)}  # jittered uplink: 3 or 4 steps
    down = {k: (None if k == 5 else 2) for k in range(ticks)}  # the telemetry of step 5 is lost
    model_n = {("up", 0, k): n for k, n in up.items()} | {("down", 0, k): n for k, n in down.items()}

    def arrivals(delays, moved=None):
        moved = moved or {}
        return [(k, moved.get(k, k + n), 0.0) for k, n in delays.items() if n is not None and k + n < ticks]

    agent = {"episode": 0, "decisions": ticks, "arrivals": arrivals(down)}
    robot = {"episode": 0, "steps": ticks, "arrivals": arrivals(up)}
    assert on_model_steps(robot, agent, model_n) == ticks
    hidden = {**robot, "arrivals": arrivals(up, {5: 10})}  # step 5 due at 9 like step 6, which is on time
    assert on_model_steps(hidden, agent, model_n) == ticks
    late = {**robot, "arrivals": arrivals(up, {4: 8})}  # step 4 due at 7: at 7 the robot holds step 3
    assert on_model_steps(late, agent, model_n) == 7
    slow_agent = {**agent, "arrivals": arrivals(down, {10: 13})}  # due at 12: the command of tick 12 differs
    assert on_model_steps(robot, slow_agent, model_n) == 12 + 3  # reaching the robot 3 ticks later at the soonest
    assert on_model_steps(robot, None, model_n) == 0  # no agent log: nothing is known to match


def test_launcher_ends_every_process_when_one_dies():
    with pytest.raises(RuntimeError, match="agent"):
        run_live("no_such_policy", LinkConfig.named("c-4", time_scale=0.5), episodes=1, max_steps=5, timeout_s=120)
    assert mp.active_children() == []


def test_ctrl_c_stops_the_three_processes():
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "recipes" / "teleop_live.py"), "--policy", "zero",
                             "--link", "c-4", "--episodes", "50", "--max-steps", "40", "--time-scale", "0.5"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True,
                            # A shell's background jobs ignore SIGINT; a terminal's foreground job does not.
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 240
        for line in proc.stdout:  # wait until the run is under way
            if "episode 0" in line or time.time() > deadline:
                break
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 130
    deadline = time.time() + 30
    while time.time() < deadline:  # no process of the run is left (multiprocessing's tracker exits last)
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        pytest.fail("processes of the run are still alive 30 s after Ctrl-C")
