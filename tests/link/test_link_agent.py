"""The ground agent's augmented state is AugmentState's; the robot's episodes are evaluate's."""

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, TransformedEnv

from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.evaluation import evaluate, run_episodes, summarize
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.link import LinkConfig
from torchrl_teleop.link.agent import AugmentedStateBuilder, HoldLast, make_controller
from torchrl_teleop.link.inprocess import HeldStatePolicy, in_process_env, in_process_evaluate
from torchrl_teleop.link.robot import make_robot
from torchrl_teleop.transforms import ActionDelay, AugmentState, CommInterruption, ObservationDelay, ReplayJitter


class _Wiggle(TensorDictModuleBase):
    """A deterministic policy whose commands differ at every step."""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self):
        super().__init__()
        self.t = 0

    def forward(self, td):
        self.t += 1
        base = torch.arange(3, dtype=torch.float32) + 1
        td.set("action", (0.4 * torch.sin(0.7 * self.t * base)).expand(*td.batch_size, 3).clone())
        return td


@pytest.mark.parametrize("d_o,extra,d_a,history,age_scale,blackout", [
    (3, [0], 3, None, "link", None),                          # c-6, K = 6
    (1, [0, 1, 0, 1, 1], 1, None, "link", None),              # the delay model's Fig. 3 check
    (2, [0, 2, 1, 0, 3, 0, 0], 2, 10, "history", (6, 11)),    # jitter, blackouts (clipped ages), a longer K
])
def test_augmented_state_equals_augment_state_for_the_same_packet_history(d_o, extra, d_a, history, age_scale,
                                                                           blackout):
    steps = 60
    faults = CommInterruption(*blackout) if blackout else None
    env = TransformedEnv(FreeFloatingEnv(seed=0),
                         Compose(ObservationDelay(d_o, jitter=ReplayJitter(extra), fault=faults), ActionDelay(d_a),
                                 AugmentState(history=history, age_scale=age_scale)))
    K = env.transform[2].history
    with torch.no_grad():
        td = env.rollout(steps, _Wiggle(), break_when_any_done=False)
    # The packet history: s_k (the true state of step k) sent at k, arriving at k + d_o + e_k unless blacked out.
    truth = torch.cat([td["belief"][:1], td["next", "belief"]])
    arrivals = {}
    for k in range(steps + 1):
        if blackout and k % blackout[1] < blackout[0]:
            continue
        arrivals.setdefault(k + d_o + extra[k % len(extra)], []).append(k)
    hold = HoldLast(initial=[0.0] * 37)
    b = AugmentedStateBuilder(history=K, uplink_lag=d_a, age_scale=age_scale)
    xs = torch.cat([td["augmented"][:1], td["next", "augmented"]])
    for t in range(steps + 1):
        for k in sorted(arrivals.get(t, []), key=lambda k: (k * 7919) % 13):  # any arrival order
            hold.offer(k, truth[k].tolist())
        obs = torch.tensor(hold.held, dtype=torch.float32)
        x = b.reset(obs, hold.age(t)) if t == 0 else b.step(td["action"][t - 1], obs, hold.age(t))
        assert torch.equal(x, xs[t]), t
    if blackout:
        assert bool(td["next", "augmented_age_clipped"].any())  # the clipped case was exercised


def test_held_state_policy_in_process_equals_library_evaluate():
    """The agent's construction of x_t, run in one process on the downlink transform's
    held observation, gives evaluate's episodes exactly; so does in_process_evaluate."""
    from torchrl_teleop.policies import pretrained

    p = pretrained.load("bsac_d6")
    episodes, seed, max_steps = 6, 0, 60
    ref = evaluate(p.actor, DelayConfig(6), "bsac", episodes=episodes, seed=seed, max_steps=max_steps)
    link = LinkConfig.named("c-6")
    env = in_process_env(link, episodes, seed, history=None, augment=False)
    torch.manual_seed(seed)
    res = summarize(run_episodes(HeldStatePolicy(p.actor, 6, 3, "link", env.batch_size), env, max_steps=max_steps),
                    seed)
    env.close()
    twin = in_process_evaluate("bsac_d6", link, episodes=episodes, seed=seed, max_steps=max_steps)
    for key in ("success_rate", "steps_mean", "steps_std", "return_mean"):
        assert res[key] == ref[key] == twin[key], key
    assert twin["augmented_by"] == "AugmentState"
    short = in_process_evaluate("bsac_d6", LinkConfig.named("r-6"), episodes=2, seed=seed, max_steps=10)
    assert short["augmented_by"].startswith("AugmentedStateBuilder")  # K = 6 < 9: the window is the policy's


def test_robot_episodes_start_from_evaluate_s_initial_states():
    n, seed = 5, 31337
    env = make_env("bsac", DelayConfig(6), num_envs=n, seed=seed)  # as evaluation.evaluate builds it
    first = env.reset()["belief"].numpy()
    sim = make_robot(seed)
    for i in range(n):
        s0 = sim.reset()[0].astype(np.float32)
        assert np.array_equal(s0, first[i]), i


def test_controllers_and_policies_by_name():
    c6 = LinkConfig.named("c-6")
    ctrl = make_controller("predictive", c6)
    assert ctrl.history == 6 and ctrl.in_key == "augmented"
    assert ctrl.info["gains"] == {"gain": 3.0, "vmax": 0.5, "kd": 6.0}  # results/classical/tuning.json
    assert make_controller("predictive", LinkConfig.named("r-6")).history == 9
    pol = make_controller("bsac_d6", LinkConfig.named("r-6"))
    assert (pol.history, pol.in_key) == (6, "augmented")  # a policy keeps its own window
    x = AugmentedStateBuilder(6, 3).reset(torch.zeros(37), 1)
    assert pol.act(x).shape == (3,)
    with pytest.raises(ValueError):
        make_controller("no_such_policy", c6)
