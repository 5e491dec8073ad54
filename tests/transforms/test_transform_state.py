"""The delay transforms as torchrl's own stateful transforms behave: clone onto
other envs, state in buffers (state_dict mid-episode, .to), native autoreset,
and the checks at their edges (order, shapes, NaN, fault arguments)."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from _delay_utils import StepIndexEnv, delay_stack
from torchrl_teleop.transforms import (
    ActionDelay,
    AugmentState,
    CommInterruption,
    JitterSampler,
    LinkFault,
    ObservationDelay,
    PacketLoss,
)


def random_policy(td):
    """Actions from torch's global generator (reproducible under a seed)."""
    td.set("action", torch.randn(td.get("observation").shape[:-1] + (1,)) * 10)
    return td


def rollout(env, steps, seed):
    torch.manual_seed(seed)
    return env.rollout(steps, policy=random_policy, break_when_any_done=False)


def assert_same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a.get(key), b.get(key)), key


# ------------------------------------------------------------------- clone
class TestClone:
    def test_stack_clone_on_another_batch_size(self):
        original = TransformedEnv(StepIndexEnv((2,)), delay_stack(2, 1, 1, 1, initial="random"))
        rollout(original, 5, seed=1)
        cloned = TransformedEnv(StepIndexEnv((3,), max_steps=[4, 9, 100]), original.transform.clone())
        fresh = TransformedEnv(StepIndexEnv((3,), max_steps=[4, 9, 100]), delay_stack(2, 1, 1, 1, initial="random"))
        assert_same(rollout(cloned, 15, seed=0), rollout(fresh, 15, seed=0))
        # the original goes on with its own batch
        assert rollout(original, 3, seed=2)["augmented"].shape[0] == 2

    def test_clone_same_batch_reads_its_own_initial_commands(self):
        # x_0's window is c_{-K}..c_{-1} of the clone's own ActionDelay, not
        # the original's (which a stale sibling pointer would give).
        original = TransformedEnv(StepIndexEnv((2,)), delay_stack(0, 0, 2, 0, initial="random"))
        rollout(original, 3, seed=5)
        cloned = TransformedEnv(StepIndexEnv((2,)), original.transform.clone())
        td = rollout(cloned, 3, seed=0)
        ad = cloned.transform[1]
        assert ad is not original.transform[1]
        window = td["augmented"][:, 0, 1:3]
        assert torch.equal(td["next", "applied_action"][:, :2, 0], window)
        fresh = TransformedEnv(StepIndexEnv((2,)), delay_stack(0, 0, 2, 0, initial="random"))
        assert_same(td, rollout(fresh, 3, seed=0))

    def test_augment_state_clone_after_other_delays(self):
        # A cloned AugmentState(history=None) resolves its history from the
        # delays of its new env.
        original = TransformedEnv(StepIndexEnv(), delay_stack(1, 0, 1, 0))
        rollout(original, 4, seed=0)
        assert original.transform[2].history == 2
        aug = original.transform[2].clone()
        cloned = TransformedEnv(StepIndexEnv(), Compose(ObservationDelay(3, jitter=1), ActionDelay(2), aug))
        fresh = TransformedEnv(StepIndexEnv(), Compose(ObservationDelay(3, jitter=1), ActionDelay(2), AugmentState()))
        assert aug.history == 6
        assert cloned.observation_spec["augmented"].shape[-1] == 1 + 6 + 1
        assert_same(rollout(cloned, 12, seed=3), rollout(fresh, 12, seed=3))

    def test_links_clone_with_another_delay_beside_them(self):
        original = TransformedEnv(StepIndexEnv(), delay_stack(1, 0, 1, 0))
        rollout(original, 4, seed=0)
        od = original.transform[0].clone()
        cloned = TransformedEnv(StepIndexEnv(), Compose(od, ActionDelay(4, jitter=1), AugmentState()))
        fresh = TransformedEnv(StepIndexEnv(), Compose(ObservationDelay(1), ActionDelay(4, jitter=1), AugmentState()))
        assert cloned.transform[2].history == 6
        assert_same(rollout(cloned, 12, seed=4), rollout(fresh, 12, seed=4))

    def test_clone_keeps_faults_once(self):
        env = TransformedEnv(StepIndexEnv(), Compose(ObservationDelay(1), PacketLoss(0.5)))
        assert len(env.transform[0].faults) == 1
        cloned = TransformedEnv(StepIndexEnv(), env.transform.clone())
        assert [type(f) for f in cloned.transform[0].faults] == [PacketLoss]
        assert cloned.transform[0].faults[0] is cloned.transform[1]
        given = ObservationDelay(1, fault=CommInterruption(2, period=4))
        assert given.clone().faults == given.faults

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
    def test_clone_on_another_device(self):
        original = TransformedEnv(StepIndexEnv((2,)), delay_stack(2, 1, 1, 1, initial="random"))
        rollout(original, 5, seed=1)
        cloned = TransformedEnv(StepIndexEnv((2,), device="cuda"), original.transform.clone())
        fresh = TransformedEnv(StepIndexEnv((2,), device="cuda"), delay_stack(2, 1, 1, 1, initial="random"))
        a, b = rollout(cloned, 10, seed=0), rollout(fresh, 10, seed=0)
        assert a.device.type == "cuda"
        assert_same(a, b)


# ------------------------------------------------------------------- state
def lossy_stack():
    return Compose(
        ObservationDelay(2, jitter=2, loss_prob=0.2),
        ActionDelay(1, jitter=2, initial="random", fault=PacketLoss(0.1)),
        AugmentState(history=8),
    )


def run_steps(env, td, steps):
    rows = []
    for _ in range(steps):
        td = random_policy(td)
        row, td = env.step_and_maybe_reset(td)
        rows.append(row)
    return torch.stack(rows, -1), td


class TestState:
    def test_state_in_buffers(self):
        env = TransformedEnv(StepIndexEnv((2,)), lossy_stack())
        assert env.transform.state_dict() == {} or all(k.endswith("_extra_state") for k in env.transform.state_dict())
        env.reset()
        names = {name for name, _ in env.transform.named_buffers()}
        expected = {"0.channel.ring0", "0.channel.arrival", "1.channel.ring0", "1.prefill.commands", "2._state.hist",
                    "2._state.xring"}
        assert {f"transforms.{n}" for n in expected} <= names

    @pytest.mark.parametrize("through_file", [False, True])
    def test_state_dict_mid_episode_continues_identically(self, through_file):
        def make():
            return TransformedEnv(StepIndexEnv((3,), max_steps=[7, 50, 50]), lossy_stack())

        a = make()
        torch.manual_seed(0)
        _, td = run_steps(a, a.reset(), 12)
        state = a.transform.state_dict()
        if through_file:
            buf = io.BytesIO()
            torch.save(state, buf)
            buf.seek(0)
            state = torch.load(buf, weights_only=True)
        in_flight_down = a.transform[0].packet_counts()["packets_in_flight"]
        in_flight_up = a.transform[1].packet_counts()["packets_in_flight"]
        assert in_flight_down.sum() > 0 and in_flight_up.sum() > 0  # packets in flight are saved

        b = make()  # never reset: it adopts the saved shapes
        b.transform.load_state_dict(state)
        b.base_env.load_state_dict(a.base_env.state_dict())  # the robot's own state
        assert torch.equal(b.transform[0].packet_counts()["packets_in_flight"], in_flight_down)
        rng = torch.get_rng_state()
        rows_a, _ = run_steps(a, td.clone(), 20)
        torch.set_rng_state(rng)
        rows_b, _ = run_steps(b, td.clone(), 20)
        assert rows_a["next", "done"].any()  # a reset happened on the way
        assert_same(rows_a, rows_b)

    def test_to_moves_the_state(self):
        env = TransformedEnv(StepIndexEnv((2,)), lossy_stack())
        env.reset()
        out = env.transform.to(torch.device("cpu"))
        assert out is env.transform
        # The views into the rings are rebuilt after the buffers move.
        ch = env.transform[0].channel
        assert ch.slots[0][0].data_ptr() == ch.get_buffer("ring0")[0].data_ptr()

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
    def test_to_cuda_mid_episode(self):
        env = TransformedEnv(StepIndexEnv((2,)), lossy_stack())
        _, td = run_steps(env, env.reset(), 5)
        env.to("cuda")
        assert all(b.device.type == "cuda" for b in env.transform.buffers())
        rows, _ = run_steps(env, td.to("cuda"), 5)
        assert rows.device.type == "cuda"

    def test_load_refuses_a_garbled_state(self):
        a = TransformedEnv(StepIndexEnv((2,)), lossy_stack())
        a.reset()
        state = a.transform.state_dict()
        del state["transforms.0.channel._extra_state"]
        b = TransformedEnv(StepIndexEnv((2,)), lossy_stack())
        with pytest.raises(RuntimeError, match="channel._extra_state"):
            b.transform.load_state_dict(state)


# ----------------------------------------------------------- native autoreset
class NativeResetStepIndexEnv(StepIndexEnv):
    """StepIndexEnv that resets itself inside ``step`` (torchrl's native
    autoreset): at a done step, ``"next"`` carries the new episode's s_0."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.__dict__["_torchrl_native_autoreset"] = True

    def _step(self, tensordict):
        out = super()._step(tensordict)
        done = out["done"].reshape(self.batch_size)
        if done.any():
            self.count.masked_fill_(done, 0)
            out.set("observation", self._obs())
        return out


class TestNativeAutoreset:
    @pytest.mark.parametrize("stack", ["constant", "random"])
    def test_same_as_torchrl_reset_path(self, stack):
        def make(cls):
            base = cls((3,), max_steps=[3, 5, 100])
            if stack == "constant":
                return TransformedEnv(base, delay_stack(2, 0, 1, 0))
            return TransformedEnv(base, Compose(
                ObservationDelay(1, jitter=2, loss_prob=0.2), ActionDelay(2, jitter=1, initial="random"), AugmentState()
            ))

        native, regular = make(NativeResetStepIndexEnv), make(StepIndexEnv)
        assert native._torchrl_native_autoreset
        torch.manual_seed(0)
        td_n = native.reset()
        torch.manual_seed(0)
        td_r = regular.reset()
        resets = 0
        for step in range(14):
            torch.manual_seed(100 + step)
            row_n, td_n = native.step_and_maybe_reset(random_policy(td_n))
            torch.manual_seed(100 + step)
            row_r, td_r = regular.step_and_maybe_reset(random_policy(td_r))
            done = row_r["next", "done"].squeeze(-1)
            resets += int(done.sum())
            # what the policy sees next: the same after a native reset
            for key in td_r.keys(True, True):
                if key == "action":  # the last action, overwritten by the policy
                    continue
                assert torch.equal(td_n.get(key), td_r.get(key)), (step, key)
            # the collected rows agree, except the observations of the
            # finished step (torchrl marks them invalid under native autoreset)
            keep = ~done
            for key in row_r.keys(True, True):
                a, b = row_n.get(key), row_r.get(key)
                if key[0] == "next" and key[-1] not in ("done", "terminated", "truncated", "reward"):
                    a, b = a[keep], b[keep]
                assert torch.equal(a, b), (step, key)
        assert resets >= 4


# ------------------------------------------------------------------ history
class TestHistory:
    def test_longer_history_than_the_link_needs(self):
        torch.manual_seed(0)
        env = TransformedEnv(StepIndexEnv((2,)), delay_stack(1, 1, 1, 1, history=9, initial="random"))
        aug = env.transform[2]
        assert (aug.history, aug.required_history) == (9, 4)
        td = env.rollout(20, policy=random_policy)
        x = td["augmented"]
        assert x.shape[-1] == 1 + 9 + 1
        a = td["action"][..., 0]
        # the window holds a_{t-9}..a_{t-1}, the initial commands before t = 0
        init = td["augmented"][:, 0, 1:10]
        for t in range(20):
            for i in range(9):
                j = t - 9 + i
                expected = a[:, j] if j >= 0 else init[:, j + 9]
                assert torch.equal(x[:, t, 1 + i], expected), (t, i)
        # the age feature is normalised by A + 1 = K - d_a - xi_a + 1 = 8
        age = td["observation_age"].squeeze(-1)
        assert torch.allclose(x[..., -1], age.clamp_max(8).float() / 8)
        # decisions pair with the applied commands as with the default history
        lag = td["next", "applied_lag"].squeeze(-1)
        valid = td["next", "applied_valid"].squeeze(-1)
        for b, t in valid.nonzero().tolist():
            j = t - lag[b, t].item()
            assert torch.equal(td["next", "decision_augmented"][b, t], x[b, j])
            assert torch.equal(td["next", "applied_action"][b, t], td["action"][b, j])

    def test_initial_commands_reserved_for_the_history(self):
        env = TransformedEnv(StepIndexEnv(), delay_stack(0, 0, 2, 0, history=6, initial="random"))
        ad = env.transform[1]
        assert ad.num_initial == 6
        td = env.reset()
        assert torch.equal(td["augmented"][1:7], ad.initial_commands(6)[:, 0])
        assert torch.equal(ad.initial_commands(2), ad.initial_commands()[-2:])
        with pytest.raises(ValueError, match="only 6 are drawn"):
            ad.initial_commands(7)
        assert ad.constant_lag == 2 and not ad.lossy
        assert ActionDelay(2, jitter=1).constant_lag is None
        assert ActionDelay(2, fault=PacketLoss(0.1)).lossy


# ------------------------------------------------------------- bad inputs
class TestOrder:
    @pytest.mark.parametrize(
        "build,match",
        [
            (lambda: Compose(AugmentState(), ObservationDelay(3), ActionDelay(3)),
             "ObservationDelay comes after AugmentState.*true, undelayed"),
            (lambda: Compose(ObservationDelay(3), AugmentState(), ActionDelay(3)),
             "ActionDelay comes after AugmentState.*applied commands"),
            (lambda: Compose(ObservationDelay(1), ObservationDelay(2)), "stacking two ObservationDelays"),
            (lambda: Compose(ActionDelay(1), ObservationDelay(1), ActionDelay(2)), "stacking two ActionDelays"),
            (lambda: TransformedEnv(TransformedEnv(StepIndexEnv(), ObservationDelay(1)), ObservationDelay(2)),
             "stacking two ObservationDelays"),
        ],
    )
    def test_wrong_order_raises(self, build, match):
        with pytest.raises(ValueError, match=match):
            built = build()
            if not isinstance(built, TransformedEnv):
                TransformedEnv(StepIndexEnv(), built)

    def test_either_link_first(self):
        env = TransformedEnv(StepIndexEnv(), Compose(ActionDelay(1), ObservationDelay(2), AugmentState()))
        assert env.transform[2].history == 3
        env.rollout(3)


class TestBadActions:
    @pytest.mark.parametrize("stack", [lambda: ActionDelay(1), lambda: delay_stack(1, 0, 1, 0)])
    def test_wrong_shape_raises(self, stack):
        env = TransformedEnv(StepIndexEnv((2,), action_dim=3), stack())
        td = env.reset()
        td["action"] = torch.ones(2, 1)
        with pytest.raises(ValueError, match=r"has shape \(2, 1\).*\(2, 3\).*not broadcast"):
            env.step(td)

    @pytest.mark.parametrize("value", [float("nan"), float("inf")])
    @pytest.mark.parametrize("stack,who", [(lambda: ActionDelay(1), "ActionDelay"),
                                           (lambda: AugmentState(), "AugmentState"),
                                           (lambda: delay_stack(1, 0, 1, 0), "AugmentState")])
    def test_nan_action_raises(self, stack, who, value):
        env = TransformedEnv(StepIndexEnv(), stack())
        td = env.reset()
        td["action"] = torch.tensor([value])
        with pytest.raises(ValueError, match=f"{who}: the action 'action' holds NaN or infinite"):
            env.step(td)


class _OutOfRange(JitterSampler):
    high = 2

    def sample(self, send_time):
        return torch.full_like(send_time, 5)


class TestLinkArguments:
    def test_jitter_out_of_declared_range_raises(self):
        env = TransformedEnv(StepIndexEnv(), ObservationDelay(1, jitter=_OutOfRange()))
        with pytest.raises(ValueError, match=r"values in \[0, high=2\].*values in \[5, 5\]"):
            env.rollout(3)
        env = TransformedEnv(StepIndexEnv(), ActionDelay(1, jitter=_OutOfRange()))
        env.reset()
        with pytest.raises(ValueError, match=r"high=2"):
            env.rollout(3)

    def test_numpy_probabilities(self):
        assert ObservationDelay(1, loss_prob=np.float32(0.5)).loss_prob == 0.5
        assert ActionDelay(1, loss_prob=np.float64(0.25)).loss_prob == 0.25
        assert PacketLoss(np.float32(0.5)).prob == 0.5
        assert CommInterruption(np.int64(2), period=np.int32(5)).duration == 2
        with pytest.raises(ValueError, match=r"loss_prob must be a float in \[0, 1\), got True"):
            ObservationDelay(1, loss_prob=True)

    def test_fault_argument(self):
        with pytest.raises(ValueError, match="fault must be None, a LinkFault"):
            ObservationDelay(1, fault="loss")
        env = TransformedEnv(StepIndexEnv(), ObservationDelay(0, fault=[CommInterruption(2, period=5), PacketLoss(0.0)]))
        td = env.rollout(9)
        assert td["next", "observation_received"][:, 0].int().tolist() == [0, 1, 1, 1, 0, 0, 1, 1, 1]

    def test_uplink_fault(self):
        # Commands sent at steps 0, 1 of every 4 are lost: the robot keeps the
        # previous command, and those rows are still valid tuples (the held
        # command was chosen by the policy), with a longer lag.
        env = TransformedEnv(StepIndexEnv(), Compose(ActionDelay(1, fault=CommInterruption(2, period=4)), AugmentState()))
        td = env.rollout(12, policy=lambda td: td.set("action", td["observation"] + 100))
        applied = td["next", "applied_action"][:, 0].tolist()
        assert applied == [0, 0, 0, 102, 103, 103, 103, 106, 107, 107, 107, 110]
        assert td["next", "uplink", "packets_lost"][-1, 0].item() == 6
        lag = td["next", "applied_lag"][:, 0]
        valid = td["next", "applied_valid"][:, 0]
        assert lag[4].item() == 1 and valid[4]
        assert torch.equal(td["next", "decision_augmented"][4], td["augmented"][3])
        # a command held longer than the link's largest lag has no decision
        # state left to pair with: not a training tuple
        assert lag[6].item() == 3 and not valid[6]

    def test_custom_link_fault(self):
        class EveryOther(LinkFault):
            def drop_mask(self, send_time):
                return send_time % 2 == 1

        env = TransformedEnv(StepIndexEnv(), ObservationDelay(0, fault=EveryOther()))
        td = env.rollout(6)
        assert td["next", "observation"][:, 0].tolist() == [0, 2, 2, 4, 4, 6]

    def test_fault_after_first_reset_refused(self):
        od = ObservationDelay(1)
        env = TransformedEnv(StepIndexEnv(), od)
        env.reset()
        with pytest.raises(RuntimeError, match="cannot change after the env's first reset"):
            od.faults = PacketLoss(0.1)
        env = TransformedEnv(StepIndexEnv(), od.clone())
        env.reset()
        with pytest.raises(RuntimeError, match="added after its ObservationDelay's first reset"):
            env.append_transform(PacketLoss(0.1))
            env.rollout(2)


@pytest.mark.parametrize("algorithm", ["bsac", "sacas", "mapping"])
def test_rollout_with_a_policy_that_requires_grad(algorithm):
    """``env.rollout(n, actor)`` outside ``torch.no_grad()``, as torchrl users write it: the
    policy's action carries a graph, the delay state must not (it used to raise "a view
    was created in no_grad mode and is being modified inplace")."""
    from torchrl_teleop.envs import FreeFloatingEnv
    from torchrl_teleop.env_factory import POLICY_KEY, DelayConfig, make_env
    from torchrl_teleop.modules import make_actor
    from torchrl_teleop.transforms import ActionNoise

    delay = DelayConfig(4, obs_jitter=1, action_jitter=1)
    outs = []
    for grad in (True, False):
        env = make_env(algorithm, delay, num_envs=2, seed=3, transforms_after=(ActionNoise(0.1),))
        torch.manual_seed(0)
        key = POLICY_KEY[algorithm]
        actor = make_actor(key, env.observation_spec[key].shape[-1], FreeFloatingEnv().action_spec, hidden=(8, 8))
        torch.manual_seed(1)
        with torch.set_grad_enabled(grad):
            td = env.rollout(12, actor, break_when_any_done=False)
        assert td["action"].requires_grad == grad
        outs.append(td.detach())
    assert_same(outs[0], outs[1])
