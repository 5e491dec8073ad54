"""A policy serves every delay its history covers, and says so when it cannot."""

from dataclasses import asdict

import pytest
import torch

from torchrl_teleop.envs import OBS_DIM as _OBS_DIMS
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.policies import check_policy_covers, load_policy, policy_history, save_policy
from torchrl_teleop.modules import make_actor
from torchrl_teleop.envs import FreeFloatingEnv

N_ACT = 3
OBS_DIM = _OBS_DIMS["free-floating"]


def _actor(k):
    torch.manual_seed(0)
    return make_actor("augmented", OBS_DIM + k * N_ACT + 1, FreeFloatingEnv().action_spec, hidden=(8, 8))


def test_history_of_a_policy():
    assert policy_history({"algorithm": "bsac", "delay": asdict(DelayConfig(6))}) == 6
    assert policy_history({"algorithm": "sacas", "delay": asdict(DelayConfig(4, obs_jitter=2))}) == 6
    assert policy_history({"algorithm": "bsac", "delay": asdict(DelayConfig(6, history=10))}) == 10
    assert policy_history({"algorithm": "mapping", "delay": asdict(DelayConfig(6))}) is None


def test_too_short_history_fails_at_once_with_what_to_do():
    meta = {"algorithm": "bsac", "delay": asdict(DelayConfig(6))}
    with pytest.raises(ValueError) as err:
        check_policy_covers(meta, DelayConfig(8))
    msg = str(err.value)
    assert "the policy's history is K=6" in msg and "needs K >= d_o + xi_o + d_a + xi_a = 8" in msg
    assert "history=8" in msg and "delay.history=8" in msg
    with pytest.raises(ValueError, match=r"K=6 .* random delay 6 .* needs K >= .* = 7"):
        check_policy_covers(meta, DelayConfig(6, obs_jitter=1))
    # evaluate refuses before building anything, with or without the file's metadata
    with pytest.raises(ValueError, match="the policy's history is K=6"):
        evaluate(_actor(6), DelayConfig(8), "bsac", episodes=1, max_steps=1, meta=meta)
    with pytest.raises(ValueError, match=r"K=6 commands \(read from its input width 56\)"):
        evaluate(_actor(6), DelayConfig(8), "bsac", episodes=1, max_steps=1)
    # other splits of the same round trip are covered
    assert check_policy_covers(meta, DelayConfig(6, obs_delay=2)).history == 6
    # mapping reads the observation: any delay
    assert check_policy_covers({"algorithm": "mapping", "delay": asdict(DelayConfig(2))}, DelayConfig(10)) == DelayConfig(10)


def test_history_argument_conflicts():
    meta = {"algorithm": "bsac", "delay": asdict(DelayConfig(6, history=10))}
    with pytest.raises(ValueError, match="asks for history=8"):
        check_policy_covers(meta, DelayConfig(6, history=8))
    with pytest.raises(ValueError, match="history=5 is too short for this link"):
        DelayConfig(6, history=5)


def test_one_long_history_policy_serves_delays_2_to_8(tmp_path):
    # K = 10 covers c-2 .. c-8 and r-4 (4 + 2 extra downlink steps)
    actor = _actor(10)
    path = tmp_path / "policy.pt"
    save_policy(path, actor, algorithm="bsac", delay=DelayConfig(6, obs_jitter=2, history=10), hidden=(8, 8),
                in_dim=OBS_DIM + 10 * N_ACT + 1)
    loaded, meta = load_policy(path)
    cases = [DelayConfig(d) for d in range(2, 9, 2)] + [DelayConfig(4, obs_jitter=2)]
    for delay in cases:
        res = evaluate(loaded, delay, "bsac", episodes=2, seed=0, max_steps=3, meta=meta)
        same = evaluate(loaded, delay, "bsac", episodes=2, seed=0, max_steps=3)  # K read from the width
        assert res == same
        assert res["episodes"] == 2


def _ages_and_features(delay, steps=30):
    from torchrl_teleop.env_factory import make_env

    env = make_env("bsac", delay, num_envs=2, seed=0)
    td = env.rollout(steps)
    age = td["observation_age"].reshape(-1)
    return age, td["augmented"][..., -1].reshape(-1)


def test_age_scale_history_gives_one_feature_per_age_on_every_covered_link():
    links = [DelayConfig(4, obs_delay=2, obs_jitter=2, action_jitter=2, history=10, age_scale="history"),
             DelayConfig(4, history=10, age_scale="history"), DelayConfig(8, history=10, age_scale="history")]
    seen = {}
    for delay in links:
        age, feat = _ages_and_features(delay)
        # min(z, A + 1) / (K + 1); no age here exceeds A = K - (d_a + xi_a)
        assert torch.allclose(feat, age.float() / 11)
        for z, f in zip(age.tolist(), feat.tolist()):
            seen.setdefault(z, set()).add(round(f, 6))
    assert all(len(v) == 1 for v in seen.values()) and len(seen) >= 3
    # the default scale moves with the uplink lag: A + 1 = K - d_a + 1
    age, feat = _ages_and_features(DelayConfig(4, history=10))
    assert torch.allclose(feat, age.float() / 9)
    age, feat = _ages_and_features(DelayConfig(8, history=10))
    assert torch.allclose(feat, age.float() / 7)


def test_age_scale_travels_with_the_policy_and_bad_values_are_named():
    meta = {"algorithm": "bsac", "delay": asdict(DelayConfig(4, obs_jitter=2, action_jitter=2, history=10, age_scale="history"))}
    assert check_policy_covers(meta, DelayConfig(8)).age_scale == "history"
    old = {"algorithm": "bsac", "delay": {k: v for k, v in asdict(DelayConfig(6, history=10)).items() if k != "age_scale"}}
    assert check_policy_covers(old, DelayConfig(8)).age_scale == "link"  # files written before the field
    with pytest.raises(ValueError, match=r"age_scale='K' is not supported; allowed values: \['link', 'history'\]"):
        DelayConfig(6, age_scale="K")
    from torchrl_teleop.transforms import AugmentState

    with pytest.raises(ValueError, match=r"age_scale=None is not supported"):
        AugmentState(age_scale=None)
