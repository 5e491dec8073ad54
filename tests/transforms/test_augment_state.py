"""AugmentState: the augmented state x_t (torchrl's TransformBase matrix + layout)."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, TransformedEnv

from _delay_utils import StepIndexEnv, delay_stack
from _transform_base import Case, TransformBase
from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay


def step_policy(td):
    return td.set("action", td["belief"] + 100.0 if "belief" in td.keys() else td["observation"] + 100.0)


class TestAugmentStateMatrix(TransformBase):
    IN_EACH_ENV = Case(delay_stack)
    CASES = {
        "single": IN_EACH_ENV,
        "serial": IN_EACH_ENV,
        "parallel": IN_EACH_ENV,
        "trans_serial": Case(functools.partial(delay_stack, 1, 0, 1, 0)),
        "trans_parallel": Case(functools.partial(delay_stack, 1, 1, 2, 0)),
    }
    ROLLOUT = {"parallel": 6, "trans_parallel": 5}

    def check_single(self, env, td):
        assert env.transform[-1].history == 2 + 1 + 1 + 1

    def check_parallel(self, env, td):
        valid = td["next", "applied_valid"].squeeze(-1)
        lag = td["next", "applied_lag"].squeeze(-1)
        # the decision state of a valid row is the augmented state of row t - lag
        for b, t in valid.nonzero().tolist():
            assert torch.equal(td["next", "decision_augmented"][b, t], td["augmented"][b, t - lag[b, t]])

    def check_trans_parallel(self, env, td):
        assert torch.equal(td["next", "decision_augmented"][:, 2:], td["augmented"][:, :3])

    def test_transform_no_env(self):
        with pytest.raises(NotImplementedError, match="parent environment"):
            AugmentState(2)(TensorDict(observation=torch.zeros(3)))

    def test_transform_compose(self):
        env = TransformedEnv(StepIndexEnv(), Compose(AugmentState(2)))
        td = env.rollout(4, policy=step_policy)
        # no delay: x_t = (s_t, a_{t-2}, a_{t-1}, 0); decision j = t
        assert td["augmented"][3].tolist() == [3, 101, 102, 0]
        assert torch.equal(td["next", "decision_augmented"], td["augmented"])
        assert torch.equal(td["next", "decision_next_augmented"], td["next", "augmented"])

    def test_transform_env(self):
        # x_t = (o_t, a_{t-3}, a_{t-2}, a_{t-1}, min(z, A + 1) / (A + 1)),
        # A = K - d_a = 2; o_t = s_{t-2}, z = 2 once t >= 2.
        env = TransformedEnv(StepIndexEnv(offset=1.0), Compose(ObservationDelay(2), ActionDelay(1), AugmentState()))
        assert env.transform[-1].history == 3
        td = env.rollout(6, policy=step_policy)
        x = td["augmented"]
        assert x[0].tolist() == pytest.approx([0, 0, 0, 0, 1 / 3])
        assert x[1].tolist() == pytest.approx([0, 0, 0, 101, 2 / 3])
        assert x[4].tolist() == pytest.approx([3, 102, 103, 104, 2 / 3])
        assert td["augmented_age_clipped"].sum() == 0

    def test_transform_model(self):
        with pytest.raises(NotImplementedError):
            torch.nn.Sequential(AugmentState(1))(TensorDict(observation=torch.zeros(3)))

    def test_transform_rb(self):
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=AugmentState(1))
        with pytest.raises(NotImplementedError):
            rb.extend(TensorDict(action=torch.zeros(4, 1), observation=torch.zeros(4, 1), batch_size=[4]))

    def test_transform_inverse(self):
        # The window holds the policy's actions, not the commands the robot
        # applied (which ActionDelay's inverse swaps in after AugmentState's).
        env = TransformedEnv(StepIndexEnv(), Compose(ActionDelay(2), AugmentState()))
        td = env.rollout(5, policy=step_policy)
        assert td["next", "augmented"][3, 1:3].tolist() == [102, 103]
        assert td["next", "applied_action"][3].tolist() == [101]


class TestAugmentStateModel:
    def test_default_history(self):
        cases = [((3, 0, 3, 0), 6), ((2, 1, 1, 2), 6), ((0, 0, 0, 0), 0), ((0, 2, 0, 0), 2)]
        for (d_o, xi_o, d_a, xi_a), k in cases:
            env = TransformedEnv(StepIndexEnv(), delay_stack(d_o, xi_o, d_a, xi_a))
            assert env.transform[-1].history == k
            assert env.observation_spec["augmented"].shape[-1] == 1 + k + 1

    def test_history_too_short_raises(self):
        with pytest.raises(ValueError, match=r"history=3 is too short.*pass history >= 4"):
            TransformedEnv(StepIndexEnv(), delay_stack(2, 0, 1, 1, history=3))
        env = TransformedEnv(StepIndexEnv(), delay_stack(2, 0, 1, 1, history=7))
        assert env.observation_spec["augmented"].shape[-1] == 1 + 7 + 1

    @pytest.mark.parametrize("history", [-1, 2.5])
    def test_bad_history(self, history):
        with pytest.raises(ValueError, match="history must be an integer >= 0"):
            AugmentState(history)

    def test_long_blackout_is_clipped_and_flagged(self):
        torch.manual_seed(0)
        env = TransformedEnv(
            StepIndexEnv(), Compose(ObservationDelay(1, loss_prob=0.7), ActionDelay(1), AugmentState())
        )
        # K = 2, A = K - d_a = 1: ages 0, 1 are covered; 2 and more clip to 1.0
        td = env.rollout(40)
        age = td["next", "observation_age"].squeeze(-1)
        feature = td["next", "augmented"][:, -1]
        clipped = td["next", "augmented_age_clipped"].squeeze(-1)
        assert (age > 1).any() and (age <= 1).any()
        assert torch.equal(clipped, age > 1)
        assert torch.allclose(feature, age.clamp_max(2).float() / 2)

    def test_decisions_under_random_uplink(self):
        torch.manual_seed(0)
        env = TransformedEnv(StepIndexEnv((3,)), delay_stack(1, 1, 1, 2))
        td = env.rollout(30, policy=step_policy)
        lag = td["next", "applied_lag"].squeeze(-1)
        valid = td["next", "applied_valid"].squeeze(-1)
        assert len(set(lag[valid].tolist())) > 1  # the lag does vary
        for b, t in valid.nonzero().tolist():
            j = t - lag[b, t].item()
            assert torch.equal(td["next", "decision_augmented"][b, t], td["augmented"][b, j])
            assert torch.equal(td["next", "decision_next_augmented"][b, t], td["next", "augmented"][b, j])
            # and the applied command is the policy's action of that decision
            assert torch.equal(td["next", "applied_action"][b, t], td["action"][b, j])


def test_docstring_examples_run():
    """The composing examples in the docstrings stay runnable."""
    import doctest

    import torchrl_teleop.transforms as pkg
    from torchrl_teleop.transforms import _jitter, action_delay, augment_state, observation_delay

    for module in (pkg, _jitter, observation_delay, action_delay, augment_state):
        result = doctest.testmod(module, raise_on_error=False, verbose=False)
        assert result.failed == 0, module.__name__
        assert result.attempted > 0, module.__name__
