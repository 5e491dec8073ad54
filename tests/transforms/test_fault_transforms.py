"""Fault and noise transforms (torchrl's TransformBase matrix + the fault statistics)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import Compose, EnvBase, SerialEnv, TransformedEnv

from _transform_base import Case, TransformBase, mock_env
from torchrl_teleop.envs import BaseMass, BaseMassDecay, FreeFloatingEnv
from torchrl_teleop.transforms import (
    ActionDelay,
    ActionNoise,
    CommInterruption,
    ObservationDelay,
    ObservationNoise,
    PacketLoss,
    PeriodicJointFailure,
    RandomJointFailure,
)


# ------------------------------------------------------------------ test envs
class EchoEnv(EnvBase):
    """A batched env whose observation is the command it executed last.

    ``observation`` ``(*B, n)`` is the action the env received at the step
    (zeros after reset) and ``count`` ``(*B, 1)`` the steps since reset; env
    ``i`` terminates after ``max_steps[i]`` steps (partial resets).
    """

    def __init__(self, batch_size=(), n_act: int = 3, max_steps=10_000):
        super().__init__(batch_size=torch.Size(batch_size))
        B = self.batch_size
        ms = torch.as_tensor(max_steps, dtype=torch.int64).expand(B).clone()
        self.register_buffer("max_steps", ms)
        self.register_buffer("count", torch.zeros(B, dtype=torch.int64))
        self.observation_spec = Composite(
            observation=Unbounded((*B, n_act), dtype=torch.float32),
            count=Unbounded((*B, 1), dtype=torch.int64),
            shape=B,
        )
        self.action_spec = Bounded(-1e6, 1e6, (*B, n_act), dtype=torch.float32)
        self.reward_spec = Unbounded((*B, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, (*B, 1), dtype=torch.bool),
            terminated=Categorical(2, (*B, 1), dtype=torch.bool),
            truncated=Categorical(2, (*B, 1), dtype=torch.bool),
            shape=B,
        )
        self.n_act = n_act

    def _reset(self, tensordict=None, **kwargs):
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.count.zero_()
        else:
            self.count.masked_fill_(reset.reshape(self.batch_size), 0)
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(
            observation=torch.zeros((*self.batch_size, self.n_act)),
            count=self.count.unsqueeze(-1).clone(),
            done=done, terminated=done.clone(), truncated=done.clone(),
            batch_size=self.batch_size,
        )

    def _step(self, tensordict):
        action = tensordict.get("action")
        self.count += 1
        term = (self.count >= self.max_steps).unsqueeze(-1)
        return TensorDict(
            observation=action.clone(),
            count=self.count.unsqueeze(-1).clone(),
            reward=torch.zeros((*self.batch_size, 1)),
            done=term.clone(), terminated=term, truncated=torch.zeros_like(term),
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        return seed


def ones_policy(td):
    """A policy that always commands 1 + t/1000 on every joint (never zero)."""
    n = td["observation"].shape[-1]
    count = td.get("count", None)
    base = torch.ones((*td.batch_size, n))
    if count is not None:
        base = base + count.to(torch.float32) / 1000
    td.set("action", base)
    return td


def periodic_factory():
    return PeriodicJointFailure(2, period=4, joints=[0, 2])


def random_factory():
    return RandomJointFailure(0.5)


def action_noise_factory():
    return ActionNoise(0.1)


def obs_noise_factory():
    return ObservationNoise(0.1)


def lossy_link_factory():
    return Compose(ObservationDelay(1), PacketLoss(0.5))


def blackout_link_factory():
    return Compose(ObservationDelay(1), CommInterruption(2, period=5))


def robot_factory():
    return FreeFloatingEnv(max_episode_steps=20, seed=0)


def mass_factory():
    return BaseMass(30.0)


def decay_factory():
    return BaseMassDecay(6.0, every=2)


def all_faults_factory():
    return Compose(
        BaseMass(30.0), BaseMassDecay(6.0, every=2), PeriodicJointFailure(2, period=4, joints=[0]),
        ObservationDelay(1), PacketLoss(1.0),
    )


def rollout_executed(env, steps):
    """Rollout with ones_policy: returns (td, executed command per step)."""
    td = env.rollout(steps, ones_policy, break_when_any_done=False)
    return td, td["next", "observation"]


def all_but_mass_factory():
    # Every fault but the base-mass ones, which need the simulator of each worker.
    return Compose(
        PeriodicJointFailure(2, period=4, joints=[0]), RandomJointFailure(0.1),
        ActionNoise(0.1), ObservationNoise(0.01), ObservationDelay(1), PacketLoss(1.0), CommInterruption(2, 5),
    )


# ============================================================ the TransformBase matrix
# The same matrix for every transform: (name, transform factory, env factory).
MATRIX = [
    ("periodic", periodic_factory, mock_env),
    ("random", random_factory, mock_env),
    ("action_noise", action_noise_factory, mock_env),
    ("obs_noise", obs_noise_factory, mock_env),
    ("packet_loss", lossy_link_factory, mock_env),
    ("interruption", blackout_link_factory, mock_env),
    ("base_mass", mass_factory, robot_factory),
    ("mass_decay", decay_factory, robot_factory),
]
FAULT_CASES = [Case(tf, ef, name) for name, tf, ef in MATRIX]


class TestMatrix(TransformBase):
    CASES = {
        "single": FAULT_CASES,
        "serial": FAULT_CASES,
        # Two workers (spawning is slow): one robot per worker carrying every
        # kind of state (a tensordict clock, the downlink channel, the simulator).
        "parallel": Case(all_faults_factory, robot_factory),
        # The mass transforms belong inside each worker (test_mass_over_batched_env).
        "trans_serial": [c for c in FAULT_CASES if c.id not in ("base_mass", "mass_decay")],
        "trans_parallel": Case(all_but_mass_factory, robot_factory),
    }
    ROLLOUT = {"single": 6, "serial": 4, "parallel": 5, "trans_serial": 4, "trans_parallel": 4}

    def check_parallel(self, env, td):
        assert td["fault_clock"].squeeze(-1).tolist() == [[0, 1, 2, 3, 4]] * 2
        failed = td["next", "joint_failed"][..., 0]
        assert failed.tolist() == [[True, True, False, False, True]] * 2
        assert (td["next", "downlink", "packets_lost"][:, -1] == 6).all()
        mass = td["next", "base_mass"].squeeze(-1)
        expected = torch.tensor([30.0, 30 * 0.94, 30 * 0.94, 30 * 0.94**2, 30 * 0.94**2])
        torch.testing.assert_close(mass, expected.expand(2, 5))

    def check_trans_parallel(self, env, td):
        assert (td["next", "downlink", "packets_lost"][:, -1] == 5).all()
        assert td["next", "joint_failed"][..., 0].tolist() == [[True, True, False, False]] * 2

    def test_mass_over_batched_env(self):
        # The mass transforms belong inside each worker (the serial and
        # parallel checks above); over a batched env they refuse clearly.
        with pytest.raises(TypeError, match="inside each worker"):
            TransformedEnv(SerialEnv(2, robot_factory), BaseMass(45.0)).reset()
        with pytest.raises(TypeError, match="inside each worker"):
            TransformedEnv(SerialEnv(2, robot_factory), BaseMassDecay(2.0)).reset()

    def test_transform_no_env(self):
        td = TensorDict(action=torch.ones(4, 3), fault_clock=torch.tensor([[0], [1], [2], [3]]), batch_size=[4])
        out = PeriodicJointFailure(2, period=4, joints=[1]).inv(td)
        assert out["action"][:, 1].tolist() == [0.0, 0.0, 1.0, 1.0]
        assert (out["action"][:, [0, 2]] == 1).all()
        assert (td["action"] == 1).all()  # the input is not modified
        with pytest.raises(KeyError, match="fault_clock"):
            PeriodicJointFailure(2).inv(TensorDict(action=torch.ones(3)))
        out = RandomJointFailure(1.0).inv(TensorDict(action=torch.ones(3)))
        assert (out["action"] == 0).all()
        out = ObservationNoise(0.0)(TensorDict(observation=torch.ones(3)))
        assert (out["observation"] == 1).all()
        with pytest.raises(NotImplementedError, match="downlink"):
            PacketLoss(0.5)(TensorDict(observation=torch.ones(3)))
        with pytest.raises(RuntimeError, match="TransformedEnv"):
            BaseMass(30.0)._reset(None, TensorDict())

    def test_transform_compose(self):
        t = Compose(ActionNoise(0.0), RandomJointFailure(1.0, joints=[2]))
        out = t.inv(TensorDict(action=torch.ones(3)))
        assert out["action"].tolist() == [1.0, 1.0, 0.0]
        env = TransformedEnv(EchoEnv((2,)), Compose(PeriodicJointFailure(1, period=2), ObservationNoise(0.0)))
        td, executed = rollout_executed(env, 6)
        assert (executed[:, ::2] == 0).all() and (executed[:, 1::2] != 0).all()

    def test_transform_env(self):
        env = TransformedEnv(EchoEnv(), PeriodicJointFailure(3, period=5, joints=1))
        td, executed = rollout_executed(env, 15)
        off = executed[:, 1] == 0
        assert off.tolist() == [t % 5 < 3 for t in range(15)]
        assert (executed[:, [0, 2]] != 0).all()
        # The collected row keeps the policy's command.
        assert (td["action"] != 0).all()

    def test_transform_model(self):
        # Inverse-only transforms leave a tensordict unchanged on the forward pass.
        model = torch.nn.Sequential(PeriodicJointFailure(5), RandomJointFailure(1.0), ActionNoise(1.0))
        td = TensorDict(action=torch.ones(3), fault_clock=torch.zeros(1, dtype=torch.int64))
        out = model(td.clone())
        assert (out["action"] == 1).all()
        noisy = torch.nn.Sequential(ObservationNoise(1.0))(TensorDict(observation=torch.zeros(1000, 3), batch_size=[1000]))
        assert 0.9 < noisy["observation"].std().item() < 1.1

    def test_transform_rb(self):
        # ReplayBuffer.extend applies the inverse transforms, sample the forward ones.
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=PeriodicJointFailure(1, period=2))
        clock = torch.arange(4).unsqueeze(-1)
        rb.extend(TensorDict(action=torch.ones(4, 3), fault_clock=clock, batch_size=[4]))
        stored = rb[:4]["action"]
        assert stored[:, 0].tolist() == [0.0, 1.0, 0.0, 1.0]
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=ObservationNoise(0.5))
        rb.extend(TensorDict(observation=torch.zeros(10, 3), batch_size=[10]))
        assert (rb.sample(10)["observation"] != 0).any()
        rb = ReplayBuffer(storage=LazyTensorStorage(10), transform=PacketLoss(0.5))
        rb.extend(TensorDict(observation=torch.zeros(4, 3), batch_size=[4]))
        with pytest.raises(NotImplementedError):
            rb.sample(2)

    def test_transform_inverse(self):
        # Before ActionDelay, the failure acts on the command that arrived
        # (u_t = a_{t-2}), after ActionDelay's own inverse.
        env = TransformedEnv(EchoEnv(), Compose(PeriodicJointFailure(5, period=10, joints=[0]), ActionDelay(2)))
        td, executed = rollout_executed(env, 30)
        applied = td["next", "applied_action"]
        off = torch.tensor([t % 10 < 5 for t in range(30)])
        assert (executed[off, 0] == 0).all()
        assert torch.equal(executed[~off, 0], applied[~off, 0])
        assert torch.equal(executed[:, 1:], applied[:, 1:])
        # u_t = a_{t-2}: the failure hits the late command, not the fresh one.
        assert torch.equal(applied[2:], td["action"][:-2])
        assert td["next", "joint_failed"][:, 0].tolist() == off.tolist()


# ============================================================ joint failures
class TestJointFailures:
    @pytest.mark.parametrize("joints,duration", [([0], 5), ([1], 10), ([2], 15), (None, 10)])
    def test_periodic_pattern_exact(self, joints, duration):
        env = TransformedEnv(EchoEnv((3,)), PeriodicJointFailure(duration, period=20, joints=joints))
        td, executed = rollout_executed(env, 70)
        chosen = [0, 1, 2] if joints is None else joints
        for j in range(3):
            off = (executed[..., j] == 0)
            if j in chosen:
                expected = torch.tensor([t % 20 < duration for t in range(70)]).expand(3, 70)
                assert torch.equal(off, expected), j
            else:
                assert not off.any(), j
        assert torch.equal(td["next", "joint_failed"], executed == 0)

    def test_periodic_partial_reset(self):
        # env 0 ends after 7 steps, env 1 runs on: env 0's pattern restarts.
        env = TransformedEnv(EchoEnv((2,), max_steps=[7, 1000]), PeriodicJointFailure(3, period=5, joints=[0]))
        td = env.rollout(16, ones_policy, break_when_any_done=False, auto_reset=True)
        clock = td["fault_clock"].squeeze(-1)
        assert clock[0].tolist() == list(range(7)) + list(range(7)) + [0, 1]
        assert clock[1].tolist() == list(range(16))
        off = td["next", "observation"][..., 0] == 0
        assert torch.equal(off, clock % 5 < 3)

    @pytest.mark.parametrize("q", [0.2, 0.5, 0.8])
    def test_random_failure_rate(self, q):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((8,)), RandomJointFailure(q))
        td, executed = rollout_executed(env, 500)
        off = (executed == 0).double()
        n = off.numel()  # 12,000 joint-steps: s.e. <= 0.005
        assert abs(off.mean().item() - q) < 0.02
        for j in range(3):
            assert abs(off[..., j].mean().item() - q) < 0.03
        # independent per joint and per step
        both = (off[..., 0] * off[..., 1]).mean().item()
        assert abs(both - q * q) < 0.03
        consecutive = (off[:, 1:, 0] * off[:, :-1, 0]).mean().item()
        assert abs(consecutive - q * q) < 0.03
        assert n == 8 * 500 * 3
        assert torch.equal(td["next", "joint_failed"], executed == 0)

    def test_random_failure_only_chosen_joints(self):
        env = TransformedEnv(EchoEnv((4,)), RandomJointFailure(0.9, joints=[1]))
        _, executed = rollout_executed(env, 50)
        assert (executed[..., [0, 2]] != 0).all()
        assert (executed[..., 1] == 0).float().mean() > 0.7

    def test_bad_joint_index_fails_when_built(self):
        with pytest.raises(ValueError, match=r"joints=\[3\].*allowed indices 0\.\.2"):
            TransformedEnv(EchoEnv(), PeriodicJointFailure(5, joints=[3])).reset()


# ============================================================ noise
class TestNoise:
    @pytest.mark.parametrize("std", [0.1, 0.5])
    def test_action_noise_std(self, std):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((8,)), ActionNoise(std))
        td, executed = rollout_executed(env, 300)
        err = executed - td["action"]
        assert abs(err.std().item() - std) < 0.03 * std
        assert abs(err.mean().item()) < 0.05 * std

    def test_action_noise_after_action_delay(self):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((8,)), Compose(ActionNoise(0.2), ActionDelay(3)))
        td, executed = rollout_executed(env, 200)
        err = executed - td["next", "applied_action"]
        assert abs(err.std().item() - 0.2) < 0.01

    def test_free_floating_clips_noisy_torques(self):
        # the robot's motors saturate: a noisy command beyond +/-0.5 N m is clipped
        env = TransformedEnv(FreeFloatingEnv(num_envs=2, seed=0), ActionNoise(100.0))
        td = env.rollout(3)
        assert torch.isfinite(td["next", "observation"]).all()

    @pytest.mark.parametrize("std", [0.005, 0.025])
    def test_observation_noise_std(self, std):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((8,)), ObservationNoise(std))
        td = env.rollout(300, ones_policy, break_when_any_done=False)
        err = td["next", "observation"] - td["action"]  # the echo is the true value
        assert abs(err.std().item() - std) < 0.03 * std
        assert (td["observation"][:, 0] != 0).all()  # the reset reading is noisy too

    def test_observation_noise_travels_with_the_packet(self):
        # Robot-side noise: the packet received at t + d is the noisy reading
        # sent at t, noise included (the belief is that reading).
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((2,)), Compose(ObservationNoise(0.1), ObservationDelay(2)))
        td = env.rollout(20, ones_policy, break_when_any_done=False)
        sent = td["next", "belief"]
        received = td["next", "observation"]
        assert torch.equal(received[:, 2:], sent[:, :-2])
        # a held packet keeps its noise: with packet loss the agent sees repeats
        env = TransformedEnv(EchoEnv((2,)), Compose(ObservationNoise(0.1), ObservationDelay(0), CommInterruption(3, 5)))
        td = env.rollout(20, ones_policy, break_when_any_done=False)
        obs = td["next", "observation"][0]  # row i holds what the agent has at t = i + 1
        # the packets of t = 5, 6, 7 are lost: t = 4's reading (noise and all) is held until t = 8
        assert all(torch.equal(obs[3], obs[i]) for i in (4, 5, 6))
        assert not torch.equal(obs[6], obs[7])


# ============================================================ base mass
class TestBaseMass:
    @pytest.mark.parametrize("mass", [30.0, 45.0, 60.0, 75.0, 90.0])
    def test_sets_mass_and_inertia(self, mass):
        base = FreeFloatingEnv(num_envs=2, seed=0)
        sim = base.sim
        env = TransformedEnv(base, BaseMass(mass))
        env.reset()
        assert base.base_mass().tolist() == [mass, mass]
        for m in base.models:
            torch.testing.assert_close(
                torch.as_tensor(m.body_inertia[sim.base_id]),
                torch.as_tensor(sim.nominal_base_inertia * mass / sim.nominal_base_mass),
            )

    def test_state_is_kept(self):
        # Setting the mass changes the mass only: the nominal mass gives the
        # nominal rollout exactly (the reset noise of the joints survives), and
        # a 0 % decay, which sets the mass every 10 steps, changes nothing.
        def run(transforms):
            base = FreeFloatingEnv(num_envs=2, seed=0)
            env = TransformedEnv(base, Compose(*transforms))
            env.set_seed(0)
            torch.manual_seed(0)
            td = env.reset()
            # the joints keep their reset noise (not qpos0 = 0)
            assert all((abs(d.qpos[-3:]) > 0).all() for d in base.sim.datas)
            obs = [td["observation"]]
            for t in range(25):
                td = env.step(td.set("action", torch.full((2, 3), 0.3 if t % 7 < 4 else -0.3)))["next"]
                obs.append(td["observation"])
            return torch.stack(obs, 1)

        ref = run([])
        torch.testing.assert_close(run([BaseMass(60.0)]), ref, rtol=0, atol=0)
        torch.testing.assert_close(run([BaseMassDecay(0.0, every=10, mass=60.0)]), ref, rtol=0, atol=0)
        torch.testing.assert_close(run([BaseMass(60.0), BaseMassDecay(0.0)]), ref, rtol=0, atol=0)
        decayed = run([BaseMassDecay(6.0, every=10)])
        torch.testing.assert_close(decayed[:, :11], ref[:, :11], rtol=0, atol=0)  # steps 0..9 at 60 kg
        # the first reduced step continues from the same state (no jump)
        jump = (decayed[:, 11] - decayed[:, 10]).abs().max()
        assert jump < 5 * (ref[:, 11] - ref[:, 10]).abs().max() + 1e-3

    def test_partial_reset_sets_only_reset_env(self):
        base = FreeFloatingEnv(num_envs=2, seed=0)
        env = TransformedEnv(base, BaseMass(45.0))
        td = env.reset()
        base.set_base_mass(10.0)  # something else changed both
        td["_reset"] = torch.tensor([[True], [False]])
        env.reset(td)
        assert base.base_mass().tolist() == [45.0, 10.0]

    def test_not_a_robot(self):
        with pytest.raises(TypeError, match="set_base_mass"):
            TransformedEnv(EchoEnv(), BaseMass(30.0)).reset()

    @pytest.mark.parametrize("m", [2.0, 4.0, 6.0])
    def test_decay_exact(self, m):
        base = FreeFloatingEnv(num_envs=2, seed=0)
        env = TransformedEnv(base, BaseMassDecay(m, every=10))
        td = env.reset()
        f = 1 - m / 100
        mass = 60.0
        for t in range(45):
            # mass during robot step t
            assert base.sim.base_mass().tolist() == [mass, mass]  # float64, exact
            td = env.step(ones_policy(td).set("action", torch.zeros(2, 3)))
            if (t + 1) % 10 == 0:
                mass = mass * f
            torch.testing.assert_close(td["next", "base_mass"], torch.full((2, 1), mass, dtype=torch.float32))
            td = td["next"]
        # the inertia follows the mass
        sim = base.sim
        torch.testing.assert_close(
            torch.as_tensor(base.models[0].body_inertia[sim.base_id]),
            torch.as_tensor(sim.nominal_base_inertia * mass / sim.nominal_base_mass),
        )
        # a full reset restores the nominal mass
        env.reset()
        assert base.base_mass().tolist() == [60.0, 60.0]

    def test_decay_partial_reset(self):
        base = FreeFloatingEnv(num_envs=2, seed=0)
        env = TransformedEnv(base, Compose(BaseMass(45.0), BaseMassDecay(10.0, every=5)))
        td = env.reset()
        for _ in range(12):
            td = env.step(td.set("action", torch.zeros(2, 3)))["next"]
        torch.testing.assert_close(base.base_mass().double(), torch.full((2,), 45 * 0.81, dtype=torch.float64))
        td["_reset"] = torch.tensor([[True], [False]])
        td = env.reset(td)
        assert td["fault_clock"].squeeze(-1).tolist() == [0, 12]
        torch.testing.assert_close(base.base_mass().double(), torch.tensor([45.0, 45 * 0.81], dtype=torch.float64))
        for _ in range(5):
            td = env.step(td.set("action", torch.zeros(2, 3)))["next"]
        # env 0 decays at its own step 5, env 1 at its step 15
        torch.testing.assert_close(base.base_mass().double(), torch.tensor([45 * 0.9, 45 * 0.9**3], dtype=torch.float64))


# ============================================================ downlink faults
def _downlink(td, name):
    return td["next", "downlink", name].squeeze(-1)


class TestDownlinkFaults:
    @pytest.mark.parametrize("where", ["after", "before"])
    def test_loss_one_never_delivers(self, where):
        ts = [ObservationDelay(2), PacketLoss(1.0)]
        if where == "before":
            ts = ts[::-1]
        env = TransformedEnv(EchoEnv((2,)), Compose(*ts))
        td = env.rollout(30, ones_policy, break_when_any_done=False)
        assert not td["next", "observation_received"].any()
        assert (td["next", "observation"] == 0).all()
        assert (_downlink(td, "packets_lost") == torch.arange(2, 32).expand(2, 30)).all()
        assert (_downlink(td, "packets_received") == 0).all()
        assert (td["next", "observation_age"].squeeze(-1) == torch.arange(2, 32)).all()

    def test_loss_rate_and_balance(self):
        torch.manual_seed(0)
        od = ObservationDelay(1, jitter=1)
        env = TransformedEnv(EchoEnv((8,)), Compose(od, PacketLoss(0.5)))
        td = env.rollout(400, ones_policy, break_when_any_done=False)
        lost = _downlink(td, "packets_lost")[:, -1].double()
        assert abs(lost.sum().item() / (8 * 401) - 0.5) < 0.03
        counts = od.packet_counts()
        total = sum(counts[k] for k in ("packets_received", "packets_late", "packets_lost", "packets_in_flight"))
        assert (total == 401).all()  # nothing dropped silently

    def test_loss_combines_with_loss_prob(self):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((8,)), Compose(ObservationDelay(1, loss_prob=0.5), PacketLoss(0.5)))
        td = env.rollout(300, ones_policy, break_when_any_done=False)
        frac = _downlink(td, "packets_lost")[:, -1].sum().item() / (8 * 301)
        assert abs(frac - 0.75) < 0.03

    def test_hold_last_under_loss(self):
        torch.manual_seed(0)
        env = TransformedEnv(EchoEnv((4,)), Compose(ObservationDelay(0), PacketLoss(0.5)))
        td = env.rollout(50, ones_policy, break_when_any_done=False)
        obs = td["next", "observation"]
        got = td["next", "observation_received"].squeeze(-1)
        truth = td["next", "belief"]
        assert torch.equal(obs[got], truth[got])
        # without a new packet the previous observation is held
        prev = torch.cat([td["observation"][:, :1], obs[:, :-1]], 1)
        assert torch.equal(obs[~got], prev[~got])

    @pytest.mark.parametrize("d_o,duration", [(0, 5), (3, 10), (3, 15), (2, 20)])
    def test_interruption_pattern_exact(self, d_o, duration):
        env = TransformedEnv(EchoEnv((2,)), Compose(ObservationDelay(d_o), CommInterruption(duration, period=20)))
        td = env.rollout(60, ones_policy, break_when_any_done=False)
        steps = range(1, 61)  # the "next" of rows 0..59

        def ok(k):
            return k >= 0 and k % 20 >= duration

        received = td["next", "observation_received"][0].squeeze(-1).tolist()
        assert received == [ok(t - d_o) for t in steps]
        lost = _downlink(td, "packets_lost")[0].tolist()
        assert lost == [sum(k % 20 < duration for k in range(t + 1)) for t in steps]
        # the held packet is the newest one sent outside a blackout
        age = td["next", "observation_age"][0].squeeze(-1).tolist()
        for t, a in zip(steps, age):
            sent = [k for k in range(t - d_o + 1) if ok(k)]
            assert a == (t - sent[-1] if sent else t + 1)

    def test_interruption_partial_reset(self):
        env = TransformedEnv(EchoEnv((2,), max_steps=[7, 1000]), Compose(ObservationDelay(0), CommInterruption(2, 5)))
        td = env.rollout(14, ones_policy, break_when_any_done=False, auto_reset=True)
        # env 1 never resets: blackout at t % 5 in {0, 1}
        assert td["next", "observation_received"][1].squeeze(-1).tolist() == [t % 5 >= 2 for t in range(1, 15)]
        # env 0 resets after 7 steps: its blackout clock restarts (t = 0, 1 of the new episode)
        got0 = td["observation_received"][0].squeeze(-1).tolist()
        assert got0[7:9] == [False, False] and got0[9] is True

    def test_no_observation_delay(self):
        with pytest.raises(RuntimeError, match="ObservationDelay"):
            TransformedEnv(EchoEnv(), PacketLoss(0.5)).reset()

    def test_added_after_first_reset(self):
        env = TransformedEnv(EchoEnv(), ObservationDelay(1))
        env.reset()
        env.append_transform(CommInterruption(5))
        with pytest.raises(RuntimeError, match="first reset"):
            env.reset()

    def test_experiment_make_env(self):
        from torchrl_teleop.env_factory import DelayConfig, make_env

        env = make_env("bsac", DelayConfig(delay=6), num_envs=2, seed=0, transforms_after=[PacketLoss(1.0)])
        td = env.rollout(10)
        assert (td["next", "downlink", "packets_lost"][:, -1] == 11).all()
        assert (td["next", "observation"] == 0).all()


# ============================================================ bad input
@pytest.mark.parametrize(
    "cls,kwargs,match",
    [
        (BaseMass, dict(mass=0.0), r"mass=0\.0 must be a finite number in \(0\.0, inf\)"),
        (BaseMass, dict(mass=float("nan")), r"mass=nan"),
        (BaseMass, dict(mass=30.0, scale_inertia="yes"), r"scale_inertia='yes' must be True or False"),
        (BaseMassDecay, dict(percent=100.0), r"percent=100\.0 must be a finite number in \[0, 100\)"),
        (BaseMassDecay, dict(percent=-1), r"percent=-1 must be a finite number in \[0\.0, 100\.0\]"),
        (BaseMassDecay, dict(percent=2, every=0), r"every must be an integer >= 1, got 0"),
        (BaseMassDecay, dict(percent=2, mass=-5.0), r"mass=-5\.0"),
        (PeriodicJointFailure, dict(duration=21, period=20), r"duration must be an integer in \[0, 20\], got 21"),
        (PeriodicJointFailure, dict(duration=5, period=0), r"period must be an integer >= 1, got 0"),
        (PeriodicJointFailure, dict(duration=5.0), r"duration must be an integer .*got 5\.0"),
        (PeriodicJointFailure, dict(duration=5, joints=[-1]), r"joints=\[-1\] must hold 0-based joint indices"),
        (PeriodicJointFailure, dict(duration=5, joints=[0, 0]), r"names a joint twice"),
        (PeriodicJointFailure, dict(duration=5, joints="1"), r"joints='1' must be None"),
        (RandomJointFailure, dict(prob=1.5), r"prob=1\.5 must be a finite number in \[0\.0, 1\.0\]"),
        (ActionNoise, dict(std=-0.1), r"std=-0\.1 must be a finite number in \[0\.0, inf\)"),
        (ObservationNoise, dict(std=float("inf")), r"std=inf"),
        (PacketLoss, dict(prob=-0.2), r"prob=-0\.2 must be a finite number in \[0\.0, 1\.0\]"),
        (PacketLoss, dict(prob=True), r"prob=True"),
        (CommInterruption, dict(duration=25, period=20), r"duration must be an integer in \[0, 20\], got 25"),
        (CommInterruption, dict(duration=5, period=-1), r"period must be an integer >= 1, got -1"),
    ],
)
def test_bad_input(cls, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


# ============================================================ the robustness recipe
def test_robustness_recipe_smoke(tmp_path, monkeypatch):
    """Two scenarios, two episodes: the CSV columns, the markdown header and
    the paper's values beside ours, the plot."""
    import csv
    import importlib.util
    import sys
    from pathlib import Path

    from torchrl_teleop.env_factory import DelayConfig

    from torchrl_teleop.policies import save_policy
    from torchrl_teleop.modules import make_actor

    delay = DelayConfig(delay=2)
    env = FreeFloatingEnv()
    in_dim = 37 + 2 * 3 + 1  # observation, K = d actions, age
    actor = make_actor("augmented", in_dim, env.action_spec, hidden=(8,))
    policy = tmp_path / "policy.pt"
    save_policy(policy, actor, algorithm="bsac", delay=delay, hidden=(8,), in_dim=in_dim)

    path = Path(__file__).resolve().parents[2] / "recipes" / "evaluate_robustness.py"
    spec = importlib.util.spec_from_file_location("evaluate_robustness", path)
    recipe = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, recipe)  # its dataclasses look themselves up there
    spec.loader.exec_module(recipe)
    out = tmp_path / "out"
    rows = recipe.main(["--policy", str(policy), "--episodes", "2", "--seed", "3",
                        "--scenarios", "packet_loss,obs_delay", "--obs-delay", "1", "--out", str(out)])
    assert [(r["scenario"], r["parameter"]) for r in rows] == [
        ("packet_loss", "0.2"), ("packet_loss", "0.5"), ("packet_loss", "0.8"), ("packet_loss", "1.0"),
        ("obs_delay", "1"),
    ]
    with open(out / "robustness.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0])[:8] == ["scenario", "parameter", "success_rate", "steps_mean", "steps_std",
                                  "collision_rate", "paper_success", "paper_steps"]
    assert table[3]["paper_success"] == "0.0" and table[3]["paper_steps"] == "250.0±0.0"
    assert float(table[3]["success_rate"]) == 0.0  # p = 1: nothing ever arrives
    md = (out / "robustness.md").read_text()
    assert "evaluate_robustness.py --policy" in md and "git commit" in md and "seed: 3" in md
    assert "Not Fig. 7" in md and "| 0.8 |" in md
    assert (out / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(SystemExit, match="unknown"):
        recipe.main(["--policy", str(policy), "--scenarios", "packet_los"])


def test_strong_decay_stops_at_min_mass():
    # 99 % every step would drive the base to ~0 kg and MuJoCo into
    # instability; the decay stops at min_mass (default 10 % of nominal).
    base = FreeFloatingEnv(num_envs=2, seed=0)
    env = TransformedEnv(base, BaseMassDecay(99, every=1))
    td = env.rollout(30, break_when_any_done=False)
    mass = td["next", "base_mass"][0, :, 0]
    assert mass.tolist() == [6.0] * 30  # 60 * 0.01 would be 0.6 kg after one step
    assert torch.isfinite(td["next", "observation"]).all()
    env = TransformedEnv(FreeFloatingEnv(seed=0), BaseMassDecay(50, every=1, min_mass=20.0))
    assert env.rollout(5)["next", "base_mass"][:, 0].tolist() == [30.0, 20.0, 20.0, 20.0, 20.0]
    with pytest.raises(ValueError, match=r"min_mass=0\.0 must be a finite number in \(0\.0, inf\)"):
        BaseMassDecay(2.0, min_mass=0.0)
    with pytest.raises(ValueError, match=r"min_mass=70\.0 must not exceed mass=60\.0"):
        BaseMassDecay(2.0, mass=60.0, min_mass=70.0)


def test_robot_faults_live_beside_the_env():
    import torchrl_teleop.envs as envs
    import torchrl_teleop.transforms as transforms
    import torchrl_teleop.transforms.faults as faults

    # one owner: the robot-side faults are envs' (transforms imports nothing of envs)
    assert not hasattr(transforms, "BaseMass") and not hasattr(faults, "BaseMassDecay")
    assert envs.BaseMass.__module__ == "torchrl_teleop.envs.faults"
