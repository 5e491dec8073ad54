"""ActionDelay: the uplink (torchrl's TransformBase matrix + the delay model)."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from _delay_utils import StepIndexEnv, reference_uplink
from _transform_base import Case, TransformBase
from torchrl_teleop.transforms import ActionDelay, AugmentState, ReplayJitter


def step_policy(td):
    """a_t = t + 100 (the observation of StepIndexEnv is t): an action names its step."""
    return td.set("action", td["observation"] + 100.0)


class TestActionDelayMatrix(TransformBase):
    IN_EACH_ENV = Case(functools.partial(ActionDelay, 2, jitter=1, initial="random"))
    CASES = {
        "single": IN_EACH_ENV,
        "serial": IN_EACH_ENV,
        "parallel": IN_EACH_ENV,
        "trans_serial": Case(functools.partial(ActionDelay, 1, jitter=2)),
        "trans_parallel": Case(functools.partial(ActionDelay, 2)),
    }
    ROLLOUT = {"parallel": 5, "trans_parallel": 5}

    def check_parallel(self, env, td):
        lag = td["next", "applied_lag"]
        assert ((lag >= 2) & (lag <= 3)).all()

    def check_trans_parallel(self, env, td):
        assert torch.equal(td["next", "applied_action"][:, 2:], td["action"][:, :3])
        assert (td["next", "applied_action"][:, :2] == 0).all()

    def test_transform_no_env(self):
        t = ActionDelay(1)
        with pytest.raises(NotImplementedError, match="parent environment"):
            t(TensorDict(action=torch.zeros(3)))
        with pytest.raises(NotImplementedError):
            t.inv(TensorDict(action=torch.zeros(3)))

    def test_transform_compose(self):
        env = TransformedEnv(StepIndexEnv(), Compose(ActionDelay(1)))
        td = env.rollout(4, policy=step_policy)
        assert td["next", "applied_action"].squeeze(-1).tolist() == [0, 100, 101, 102]

    def test_transform_env(self):
        env = TransformedEnv(StepIndexEnv(), ActionDelay(3))
        td = env.rollout(7, policy=step_policy)
        applied = td["next", "applied_action"].squeeze(-1)
        assert applied.tolist() == [0, 0, 0, 100, 101, 102, 103]
        assert (td["next", "applied_lag"] == 3).all()
        assert td["next", "applied_valid"].squeeze(-1).tolist() == [False] * 3 + [True] * 4
        assert td["next", "uplink", "packets_received"].squeeze(-1).tolist() == [0, 0, 0, 1, 2, 3, 4]

    def test_transform_model(self):
        model = torch.nn.Sequential(ActionDelay(1))
        with pytest.raises(NotImplementedError):
            model(TensorDict(action=torch.zeros(3)))

    def test_transform_rb(self):
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=ActionDelay(1))
        with pytest.raises(NotImplementedError):
            rb.extend(TensorDict(action=torch.zeros(4, 1), batch_size=[4]))

    def test_transform_inverse(self):
        # The base env receives the applied command; the row keeps the policy's.
        env = TransformedEnv(StepIndexEnv(), ActionDelay(2))
        td = env.rollout(6, policy=step_policy)
        assert td["action"].squeeze(-1).tolist() == [100, 101, 102, 103, 104, 105]
        assert td["next", "reward"].squeeze(-1).tolist() == [0, 0, 100, 101, 102, 103]
        assert torch.equal(td["next", "reward"], td["next", "applied_action"])


class TestActionDelayModel:
    @pytest.mark.parametrize("delay,extra", [(0, [1, 0, 2, 0, 0, 3, 0, 1]), (2, [0, 2, 1, 0, 0, 1, 2, 0])])
    def test_jitter_matches_reference(self, delay, extra):
        T = 16
        extra_t = [extra[j % len(extra)] for j in range(T)]
        env = TransformedEnv(StepIndexEnv(), ActionDelay(delay, jitter=ReplayJitter(extra)))
        td = env.rollout(T, policy=step_policy)
        applied = td["next", "applied_action"].squeeze(-1)
        lag = td["next", "applied_lag"].squeeze(-1)
        valid = td["next", "applied_valid"].squeeze(-1)
        late = td["next", "uplink", "packets_late"].squeeze(-1)
        for t, (j, n_late) in enumerate(reference_uplink(extra_t, delay, T)):
            assert lag[t] == t - j, t
            assert valid[t] == (j >= 0), t
            assert applied[t] == (100 + j if j >= 0 else 0), t
            assert late[t] == n_late, t
        assert late[-1] > 0
        assert torch.equal(td["next", "reward"], td["next", "applied_action"])

    def test_random_initial(self):
        torch.manual_seed(0)
        env = TransformedEnv(ContinuousActionVecMockEnv(), ActionDelay(3, initial="random"))
        low, high = env.action_spec.space.low, env.action_spec.space.high
        first = env.rollout(3)["next", "applied_action"]
        second = env.rollout(3)["next", "applied_action"]
        assert ((first >= low) & (first <= high)).all()
        assert (first != 0).all()
        # one command per step of the initial fill, drawn anew at every reset
        assert not torch.equal(first[0], first[1])
        assert not torch.equal(first, second)

    def test_random_initial_needs_bounds(self):
        base = StepIndexEnv()
        base.action_spec = Unbounded((1,))
        with pytest.raises(ValueError, match="initial='random'"):
            TransformedEnv(base, ActionDelay(1, initial="random")).reset()

    def test_random_initial_is_the_history_of_augment_state(self):
        # The initial commands the robot applies are the actions before t = 0
        # that AugmentState puts in x: with d_a = 2, K = 2, x_0's window is
        # (c_{-2}, c_{-1}) and the robot applies c_{-2} at t = 0, c_{-1} at t = 1.
        torch.manual_seed(0)
        env = TransformedEnv(
            ContinuousActionVecMockEnv(), Compose(ActionDelay(2, initial="random"), AugmentState())
        )
        td = env.rollout(3)
        n_act = env.action_spec.shape[-1]
        n_obs = td["observation"].shape[-1]
        window = td["augmented"][0, n_obs : n_obs + 2 * n_act].view(2, n_act)
        assert torch.equal(td["next", "applied_action"][:2], window)

    def test_partial_reset_clears_only_that_env(self):
        env = TransformedEnv(StepIndexEnv((2,), max_steps=[3, 100]), ActionDelay(2))
        td = env.reset()
        for _ in range(3):
            td = step_mdp(env.step(step_policy(td)))
        assert td["done"].squeeze(-1).tolist() == [True, False]
        td["_reset"] = td["done"].clone()
        td = env.reset(td)
        applied = []
        for _ in range(3):
            out = env.step(step_policy(td))
            applied.append(out["next", "applied_action"].squeeze(-1).tolist())
            td = step_mdp(out)
        # env 0 starts over (initial zeros, then its new a_0 = 100); env 1 goes
        # on applying a_{t-2} of its running episode (t = 3, 4, 5)
        assert applied == [[0, 101], [0, 102], [100, 103]]
        counts = env.transform.packet_counts()
        assert counts["packets_received"].tolist() == [1, 4]
        assert counts["packets_in_flight"].tolist() == [2, 2]


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(delay=-3), "delay must be an integer >= 0"),
        (dict(delay=2.0), "delay must be an integer >= 0"),
        (dict(delay=1, jitter=-1), r"jitter \(xi\) must be an integer >= 0"),
        (dict(delay=1, jitter="2"), "jitter must be None, an integer xi >= 0"),
        (dict(delay=1, initial="uniform"), r"initial must be one of \('zeros', 'random'\)"),
        (dict(delay=1, loss_prob=-0.1), r"loss_prob must be a float in \[0, 1\)"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ActionDelay(**kwargs)
