"""The training tuple of robot step t (docs/keys.md) comes from the steps the
delay model says, for constant and random delays, across collector batches and
partial resets; every split of the round-trip delay yields the same tuples;
and the full stack runs on Gymnasium, dm_control and FreeFloating envs."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from _delay_utils import LinearEnv, StepIndexEnv, reference_link, reference_uplink
from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay, ReplayJitter

OFFSET = 100.0  # a_j = s_j + OFFSET = j + 100: an action names its decision step


def counting_env(d_o, jit_o, d_a, jit_a, max_steps=(7, 11, 5)):
    return TransformedEnv(
        StepIndexEnv((len(max_steps),), max_steps=list(max_steps)),
        Compose(
            ObservationDelay(d_o, jitter=jit_o),
            ActionDelay(d_a, jitter=jit_a),
            AugmentState(),
            StepCounter(),
        ),
    )


def collect(env, frames_per_batch, total_frames):
    policy = TensorDictModule(lambda b: b + OFFSET, in_keys=["belief"], out_keys=["action"])
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        auto_register_policy_transforms=False,
    )
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return batches


def episodes(batches):
    """Rows of every episode, keyed by (env, trajectory id), in time order.

    The batches are concatenated back along time; a row knows its step t from
    StepCounter, independently of the transforms under test."""
    data = torch.cat(batches, dim=1)
    out = {}
    for b in range(data.shape[0]):
        for i in range(data.shape[1]):
            row = data[b, i]
            key = (b, int(row["collector", "traj_ids"]))
            out.setdefault(key, []).append(row)
    return out


def check_tuples(eps, d_o, d_a, K, extra_o=None, extra_a=None):
    """Checks every field of the training tuple of each row against the
    delay model. ``extra_*``: the forced extra delays (None: constant)."""
    n_rows = n_valid = 0
    for (b, _), rows in eps.items():
        T = len(rows)
        steps = [int(r["step_count"]) for r in rows]
        if steps[0] != 0:
            # the first batch's rows of an episode cut by the end of collection
            continue
        assert steps == list(range(T))
        # ReplayJitter replays its list cyclically, by send step in the episode
        cyc = lambda e: [e[k % len(e)] for k in range(T + 1)] if e else [0] * (T + 1)  # noqa: E731
        down = reference_link(cyc(extra_o), d_o, T + 1)
        up = reference_uplink(cyc(extra_a), d_a, T + 1)
        for t, row in enumerate(rows):
            n_rows += 1
            nxt = row["next"]
            # b_j = s_t and b_{j+1} = s_{t+1}
            assert row["belief"].item() == t and nxt["belief"].item() == t + 1
            # the observation the agent holds at t and t + 1
            for tt, td in ((t, row), (t + 1, nxt)):
                held = down[tt][0]
                assert td["observation_age"].item() == tt - held, (b, t)
                assert td["observation"].item() == (held if held >= 0 else 0.0), (b, t)
            # a_j = u_t, the command the robot applied at t, with j = t - lag
            j = up[t][0]
            assert nxt["applied_lag"].item() == t - j, (b, t)
            assert nxt["applied_valid"].item() == (j >= 0), (b, t)
            assert nxt["applied_action"].item() == (j + OFFSET if j >= 0 else 0.0), (b, t)
            # r_t is the robot's reward under u_t
            assert nxt["reward"].item() == nxt["applied_action"].item()
            # x_t: the last K policy actions, zeros before t = 0
            window = row["augmented"][1 : 1 + K].tolist()
            assert window == [k + OFFSET if k >= 0 else 0.0 for k in range(t - K, t)]
            if j >= 0:
                n_valid += 1
                # x_j and x_{j+1} are the augmented states of rows j and j + 1
                assert torch.equal(nxt["decision_augmented"], rows[j]["augmented"])
                assert torch.equal(nxt["decision_next_augmented"], rows[j]["next", "augmented"])
                if j + 1 < T:
                    assert torch.equal(nxt["decision_next_augmented"], rows[j + 1]["augmented"])
        # the robot's flags of its own step
        assert rows[-1]["next", "terminated"].item() == (T == [7, 11, 5][b])
    return n_rows, n_valid


@pytest.mark.parametrize(
    "d_o,d_a",
    [(2, 1), (0, 3), (3, 0)],
)
def test_constant_delays_across_batches_and_resets(d_o, d_a):
    env = counting_env(d_o, 0, d_a, 0)
    # 4 steps per batch: no episode length (7, 11, 5) is a multiple of it
    batches = collect(env, frames_per_batch=12, total_frames=12 * 9)
    eps = episodes(batches)
    assert sum(1 for (b, _), r in eps.items() if b == 2) >= 6  # several resets of env 2
    n_rows, n_valid = check_tuples(eps, d_o, d_a, K=d_o + d_a)
    assert n_rows > 80 and n_valid > 40


def test_forced_random_delays_across_batches_and_resets():
    extra_o = [0, 2, 1, 0, 0, 2, 1, 1, 0, 2, 0]
    extra_a = [1, 0, 0, 2, 1, 0, 2, 0, 0, 1, 1]
    env = counting_env(1, ReplayJitter(extra_o), 1, ReplayJitter(extra_a))
    batches = collect(env, frames_per_batch=9, total_frames=9 * 12)
    eps = episodes(batches)
    n_rows, n_valid = check_tuples(eps, 1, 1, K=1 + 2 + 1 + 2, extra_o=extra_o, extra_a=extra_a)
    assert n_rows > 80 and n_valid > 40
    late = torch.cat(batches, 1)["next", "downlink", "packets_late"]
    assert late.max() > 0  # reordering did happen on the downlink


def test_uniform_random_delays_lookup():
    """UniformJitter: the realised delays are unknown, so each field is
    checked against the row it must come from."""
    torch.manual_seed(0)
    env = counting_env(1, 2, 1, 2, max_steps=(9, 13, 6))
    eps = episodes(collect(env, frames_per_batch=15, total_frames=15 * 8))
    lags = set()
    for rows in eps.values():
        if int(rows[0]["step_count"]) != 0:
            continue
        for t, row in enumerate(rows):
            nxt = row["next"]
            age = row["observation_age"].item()
            assert row["observation"].item() == (t - age if age <= t else 0.0)
            lag = nxt["applied_lag"].item()
            lags.add(lag)
            j = t - lag
            assert 0 <= lag <= 1 + 2
            assert nxt["applied_valid"].item() == (j >= 0)
            if j >= 0:
                assert nxt["applied_action"].item() == rows[j]["action"].item()
                assert torch.equal(nxt["decision_augmented"], rows[j]["augmented"])
                assert torch.equal(nxt["decision_next_augmented"], rows[j]["next", "augmented"])
    assert len(lags) > 1


def _split_tuples(d_o, d_a, T=40):
    env = TransformedEnv(
        LinearEnv(), Compose(ObservationDelay(d_o), ActionDelay(d_a), AugmentState())
    )
    assert env.transform[-1].history == 6
    w = torch.linspace(-0.4, 0.5, 8)

    def act(x):
        # a function of x without its age (the age is d_o by definition and is
        # the one thing that differs between splits); blind (nothing received,
        # held zeros) means "do nothing", like the initial fill
        blind = (x[..., :2] == 0).all(-1, keepdim=True)
        return torch.where(blind, 0.0, torch.tanh(x[..., :-1] @ w).unsqueeze(-1))

    policy = TensorDictModule(act, in_keys=["augmented"], out_keys=["action"])
    td = env.rollout(T, policy=policy)
    return {
        "x": td["next", "decision_augmented"][..., :-1],
        "a": td["next", "applied_action"],
        "b": td["belief"],
        "r": td["next", "reward"],
        "x_next": td["next", "decision_next_augmented"][..., :-1],
        "b_next": td["next", "belief"],
        "valid": td["next", "applied_valid"].squeeze(-1),
    }


def test_split_invariance():
    """d_o + d_a = 6: every split yields the same (x_j, a_j, b_j, r, x_{j+1},
    b_{j+1}) tuple at every robot step after the initial fill (Fig. 7)."""
    ref = _split_tuples(0, 6)
    assert ref["valid"].tolist() == [False] * 6 + [True] * 34
    assert ref["a"][6:].abs().sum() > 0 and ref["b"].std() > 0  # the policy acts
    for d_o in range(1, 7):
        out = _split_tuples(d_o, 6 - d_o)
        assert out["valid"][: 6 - d_o].sum() == 0 and out["valid"][6 - d_o :].all()
        for k in ("x", "a", "b", "r", "x_next", "b_next"):
            torch.testing.assert_close(out[k][6:], ref[k][6:], rtol=0, atol=1e-6, msg=f"{k}, d_o={d_o}")


def _check_stack_alignment(td, d_o, d_a, batch_dims=0):
    """Constant delays: o_t = s_{t-d_o}, u_t = a_{t-d_a}, x_j = x_{t-d_a}."""
    T = td.shape[batch_dims]
    sl = lambda a, b: (slice(None),) * batch_dims + (slice(a, b),)  # noqa: E731
    beliefs = torch.cat([td["belief"][sl(0, 1)], td["next", "belief"]], batch_dims)
    assert torch.equal(td["next", "observation"][sl(d_o - 1, None)], beliefs[sl(0, T + 1 - d_o)])
    assert torch.equal(td["next", "applied_action"][sl(d_a, None)], td["action"][sl(0, T - d_a)])
    assert torch.equal(td["next", "decision_augmented"][sl(d_a, None)], td["augmented"][sl(0, T - d_a)])


def test_stack_on_gym_pendulum():
    pytest.importorskip("gymnasium")
    from torchrl.envs import GymEnv

    env = TransformedEnv(
        GymEnv("Pendulum-v1"),
        Compose(ObservationDelay(2), ActionDelay(1, initial="random"), AugmentState()),
    )
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(12)
    assert td["augmented"].shape == (12, 3 + 3 * 1 + 1)
    _check_stack_alignment(td, 2, 1)
    # Pendulum's reward is a function of the applied torque: under the
    # initial random command it differs from what the policy asked
    assert not torch.equal(td["next", "applied_action"][0], td["action"][0])


def test_stack_on_dm_control():
    pytest.importorskip("dm_control")
    from torchrl.envs import DMControlEnv

    env = TransformedEnv(
        DMControlEnv("cartpole", "swingup"),
        Compose(
            ObservationDelay(1, jitter=1, in_keys=["position", "velocity"]),
            ActionDelay(2),
            AugmentState(),
        ),
    )
    check_env_specs(env)
    td = env.rollout(10)
    # 3 + 2 observed (concatenated), K = 1 + 1 + 2 = 4 actions, age
    assert td["augmented"].shape == (10, 5 + 4 + 1)
    assert torch.equal(td["next", "applied_action"][2:], td["action"][:-2])
    age = td["next", "observation_age"].squeeze(-1)
    true = torch.cat([td["belief"][:1], td["next", "belief"]])
    for t in range(10):
        src = t + 1 - age[t].item()
        if src >= 0:
            assert torch.equal(td["next", "augmented"][t, :5], true[src].to(td["augmented"].dtype))


def test_stack_on_free_floating():
    envs = pytest.importorskip("torchrl_teleop.envs")
    FreeFloatingEnv = getattr(envs, "FreeFloatingEnv", None)
    if FreeFloatingEnv is None:
        pytest.skip("FreeFloatingEnv is not available")
    env = TransformedEnv(
        FreeFloatingEnv(num_envs=4, seed=0),
        Compose(ObservationDelay(3), ActionDelay(3, initial="random"), AugmentState()),
    )
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(8, break_when_any_done=False)
    # The alignment below holds within one episode: a seed whose targets are not
    # captured in the first 8 steps (an unseeded draw can start next to the target).
    assert not td["next", "done"].any()
    assert td.batch_size == (4, 8)
    assert td["observation"].shape == (4, 8, 37) and td["belief"].shape == (4, 8, 37)
    assert td["augmented"].shape == (4, 8, 37 + 6 * 3 + 1)
    u = td["next", "applied_action"]
    assert ((u >= -0.5) & (u <= 0.5)).all()
    _check_stack_alignment(td, 3, 3, batch_dims=1)
