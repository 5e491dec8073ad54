"""ObservationDelay: the downlink (torchrl's TransformBase matrix + the delay model)."""

from __future__ import annotations

import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import CatTensors, Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from _delay_utils import StepIndexEnv, reference_link
from _transform_base import Case, TransformBase
from torchrl_teleop.transforms import JitterSampler, ObservationDelay, ReplayJitter, UniformJitter


def _series(td, key):
    """Values of ``key`` at t = 0..T from a rollout (root of row 0, then next)."""
    return torch.cat([td[key][..., :1, :], td["next", key]], dim=-2)


class TestObservationDelayMatrix(TransformBase):
    IN_EACH_ENV = Case(functools.partial(ObservationDelay, 2, jitter=1))
    CASES = {
        "single": IN_EACH_ENV,
        "serial": IN_EACH_ENV,
        "parallel": IN_EACH_ENV,
        "trans_serial": Case(functools.partial(ObservationDelay, 1, jitter=2)),
        "trans_parallel": Case(functools.partial(ObservationDelay, 1)),
    }
    ROLLOUT = {"single": 5, "parallel": 4, "trans_parallel": 4}

    def check_single(self, env, td):
        # the held observation is not the true one while the delay lasts
        assert (td["observation"][0] == 0).all()
        assert (td["belief"][0] != 0).any()

    def check_parallel(self, env, td):
        assert td["observation_age"].shape == (2, 4, 1)
        assert (td["observation_age"][:, 0] == 1).all()

    def check_trans_parallel(self, env, td):
        # the true state goes to belief, the observation follows one step later
        assert (td["next", "observation"][:, 0] == td["belief"][:, 0]).all()

    def test_transform_no_env(self):
        t = ObservationDelay(1)
        with pytest.raises(NotImplementedError, match="parent environment"):
            t(TensorDict(observation=torch.zeros(3)))

    def test_transform_compose(self):
        env = TransformedEnv(StepIndexEnv(offset=1.0), Compose(ObservationDelay(2)))
        td = env.rollout(5)
        obs = _series(td, "observation").squeeze(-1)
        # o_t = s_{t-2} = t - 1 for t >= 2, zeros before
        assert obs.tolist() == [0, 0, 1, 2, 3, 4]

    def test_transform_env(self):
        env = TransformedEnv(StepIndexEnv(offset=1.0), ObservationDelay(3))
        td = env.rollout(6)
        age = _series(td, "observation_age").squeeze(-1)
        received = _series(td, "observation_received").squeeze(-1)
        belief = _series(td, "belief").squeeze(-1)
        assert age.tolist() == [1, 2, 3, 3, 3, 3, 3]
        assert received.tolist() == [False] * 3 + [True] * 4
        assert belief.tolist() == [1, 2, 3, 4, 5, 6, 7]

    def test_transform_model(self):
        model = torch.nn.Sequential(ObservationDelay(1))
        with pytest.raises(NotImplementedError):
            model(TensorDict(observation=torch.zeros(3)))

    def test_transform_rb(self):
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=ObservationDelay(1))
        rb.extend(TensorDict(observation=torch.zeros(4, 3), batch_size=[4]))
        with pytest.raises(NotImplementedError):
            rb.sample(2)

    def test_transform_inverse(self):
        # Not invertible: the action reaches the env unchanged.
        env = TransformedEnv(StepIndexEnv(), ObservationDelay(2))
        td = env.rollout(4)
        assert (td["next", "reward"] == td["action"][..., :1]).all()


class TestObservationDelayModel:
    def test_fig3_worked_example(self):
        # d_o = 1, xi = 1, extra delays 0,1,0,1,1 for s_0..s_4 (Fig. 3). The
        # figure receives nothing from s_5 by t = 6, so s_5 (and s_6) get 1.
        jitter = ReplayJitter([0, 1, 0, 1, 1, 1, 1])
        assert jitter.high == 1
        env = TransformedEnv(StepIndexEnv(offset=10.0), ObservationDelay(1, jitter=jitter))
        td = env.rollout(6)
        obs = _series(td, "observation").squeeze(-1).tolist()
        age = _series(td, "observation_age").squeeze(-1).tolist()
        received = _series(td, "observation_received").squeeze(-1).tolist()
        late = _series(td, ("downlink", "packets_late")).squeeze(-1).tolist()
        got = _series(td, ("downlink", "packets_received")).squeeze(-1).tolist()
        # s_k reads 10 + k; 0 is PHI (nothing received yet)
        assert obs == [0, 10, 10, 12, 12, 13, 14]
        assert received == [False, True, False, True, False, True, True]
        assert age == [1, 1, 2, 1, 2, 2, 2]
        # s_1 arrives with s_2 at t = 3 and is discarded as late
        assert late == [0, 0, 0, 1, 1, 1, 1]
        assert got == [0, 1, 1, 2, 2, 3, 4]

    @pytest.mark.parametrize("delay,extra", [(0, [2, 0, 1, 0, 3, 0, 0, 2]), (2, [1, 1, 0, 0, 1, 0, 1, 0])])
    def test_matches_reference(self, delay, extra):
        T = 16
        env = TransformedEnv(
            StepIndexEnv(offset=0.0), ObservationDelay(delay, jitter=ReplayJitter(extra))
        )
        td = env.rollout(T - 1)
        ref = reference_link([extra[k % len(extra)] for k in range(T)], delay, T)
        obs = _series(td, "observation").squeeze(-1)
        age = _series(td, "observation_age").squeeze(-1)
        received = _series(td, "observation_received").squeeze(-1)
        late = _series(td, ("downlink", "packets_late")).squeeze(-1)
        for t, (held, got, n_late) in enumerate(ref):
            assert age[t] == t - held, t
            assert received[t] == got, t
            assert late[t] == n_late, t
            assert obs[t] == (held if held >= 0 else 0), t

    def test_uniform_jitter_invariants(self):
        torch.manual_seed(0)
        env = TransformedEnv(StepIndexEnv((8,)), ObservationDelay(1, jitter=3))
        td = env.rollout(40)
        obs = _series(td, "observation").squeeze(-1)  # (8, 41)
        age = _series(td, "observation_age").squeeze(-1)
        t = torch.arange(41).expand(8, 41)
        started = age <= t  # something was received
        # the held observation is the state sent ``age`` steps ago
        assert (obs[started] == (t - age)[started].float()).all()
        # newest wins: the send step of the held state never goes back
        assert ((t - age).diff(dim=-1) >= 0).all()
        assert (age[started] <= 1 + 3).all() and (age[:, 4:] <= 4).all()
        late = td["next", "downlink", "packets_late"][:, -1]
        assert late.sum() > 0  # reordering happened and was counted
        # nothing dropped silently: received + late + in flight = sent
        counts = env.transform.packet_counts()
        total = counts["packets_received"] + counts["packets_late"] + counts["packets_lost"]
        assert (total + counts["packets_in_flight"] == 41).all()
        assert (counts["packets_late"] == late.squeeze(-1)).all()

    def test_packet_loss_counted(self):
        torch.manual_seed(1)
        env = TransformedEnv(StepIndexEnv((4,)), ObservationDelay(1, jitter=1, loss_prob=0.3))
        td = env.rollout(60)
        counts = env.transform.packet_counts()
        assert (counts["packets_lost"] > 0).all()
        total = sum(counts[k] for k in counts)
        assert (total == 61).all()
        # a lost state is never received: held send steps are a subset of
        # the ones that were not lost (ages jump over them)
        age = td["next", "observation_age"].squeeze(-1)
        assert (age.max() > 2)  # blackouts longer than d + xi happen

    def test_partial_reset_clears_only_that_env(self):
        env = TransformedEnv(StepIndexEnv((3,), max_steps=[4, 100, 100], offset=1.0), ObservationDelay(2))
        td = env.reset()
        for _ in range(4):
            td["action"] = torch.zeros(3, 1)
            td = env.step(td)
            done = td["next", "done"].clone()
            td = step_mdp(td)
        assert done.squeeze(-1).tolist() == [True, False, False]
        td["_reset"] = done
        td = env.reset(td)
        # env 0: fresh queue (PHI, age 1); envs 1, 2: still hold s_2 = 3
        assert td["observation"].squeeze(-1).tolist() == [0, 3, 3]
        assert td["observation_age"].squeeze(-1).tolist() == [1, 2, 2]
        td["action"] = torch.zeros(3, 1)
        td = env.step(td)["next"]
        assert td["observation"].squeeze(-1).tolist() == [0, 4, 4]
        td["action"] = torch.zeros(3, 1)
        td = env.step(td)["next"]
        assert td["observation"].squeeze(-1).tolist() == [1, 5, 5]
        assert td["downlink", "packets_received"].squeeze(-1).tolist() == [1, 5, 5]

    def test_several_in_keys_one_packet(self):
        pytest.importorskip("dm_control")
        from torchrl.envs import DMControlEnv

        base = DMControlEnv("cartpole", "swingup")
        env = TransformedEnv(base, ObservationDelay(2, in_keys=["position", "velocity"]))
        check_env_specs(env)
        td = env.rollout(5)
        assert td["belief"].shape == (5, 5)  # 3 + 2, flattened and concatenated
        assert (td["position"][:2] == 0).all() and (td["velocity"][:2] == 0).all()
        # both keys travel in the same packet: o_t = s_{t-2} for both
        true = torch.cat([td["belief"][:1], td["next", "belief"]])
        assert torch.equal(td["next", "position"][2:], true[1:4, :3])
        assert torch.equal(td["next", "velocity"][2:], true[1:4, 3:])

    def test_cat_tensors_first(self):
        pytest.importorskip("dm_control")
        from torchrl.envs import DMControlEnv

        env = TransformedEnv(
            DMControlEnv("cartpole", "swingup"),
            Compose(CatTensors(["position", "velocity"], "observation"), ObservationDelay(1)),
        )
        check_env_specs(env)
        td = env.rollout(3)
        assert torch.equal(td["next", "observation"][1:], td["belief"][1:])


class _NegativeSampler(JitterSampler):
    high = -1


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(delay=-1), "delay must be an integer >= 0"),
        (dict(delay=1.5), "delay must be an integer >= 0"),
        (dict(delay=True), "delay must be an integer"),
        (dict(delay=1, jitter=-2), r"jitter \(xi\) must be an integer >= 0"),
        (dict(delay=1, jitter=0.5), "jitter must be None, an integer xi >= 0"),
        (dict(delay=1, jitter=_NegativeSampler()), r"jitter.high must be an integer >= 0"),
        (dict(delay=1, loss_prob=1.0), r"loss_prob must be a float in \[0, 1\)"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ObservationDelay(**kwargs)


def test_replay_jitter_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        ReplayJitter([])
    with pytest.raises(ValueError, match=r"ReplayJitter delays\[1\] must be an integer >= 0"):
        ReplayJitter([0, -1])
    with pytest.raises(ValueError, match=r"jitter \(xi\) must be an integer >= 0"):
        UniformJitter(-1)
