"""The pretrained-policy API: shipped policies by name, their exact env and delay stack,
the refusal of a mismatched env, model cards that state only measured numbers."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_teleop.policies import pretrained
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.envs.wrappers import DelayWrapper
from torchrl_teleop.transforms import ObservationNoise

ROOT = Path(__file__).resolve().parents[2]
NAMES = ["bsac_d6", "bsac_d6_obstacle_avoidance", "bsac_d6_obstacles", "mapping_d6", "sac_d6", "sacas_d6"]


@pytest.fixture(scope="module")
def policies():
    return {n: pretrained.load(n) for n in NAMES}


def test_list_policies():
    assert pretrained.list_policies() == NAMES
    assert pretrained.results_dir() == ROOT / "results"


@pytest.mark.parametrize("name", NAMES)
def test_load_gives_the_training_env_and_stack(policies, name):
    p = policies[name]
    env = p.make_env(seed=0)
    assert pretrained.delay_stack(env) == p.expected_stack
    pretrained.check_env(p, env)
    pretrained.check_env(name, p.make_gym_env())  # by name, and on the Gymnasium env
    assert env.observation_spec[p.in_key].shape[-1] == p.in_dim
    assert env.base_env.cfg.obstacles == (((-0.12, 0.0, 0.0, 0.05), (0.12, 0.0, 0.0, 0.05)) if "obstacle" in name else ())
    td = env.reset()
    with torch.no_grad():
        a1, a2 = p.actor(td.clone())["action"], p.actor(td.clone())["action"]
        with set_exploration_type(ExplorationType.RANDOM):
            a3 = p.actor(td.clone())["action"]
    assert torch.equal(a1, a2) and not torch.equal(a1, a3)  # deterministic by default, samples when asked


def test_the_stacks_read_as_trained(policies):
    assert policies["sac_d6"].expected_stack == {"links": False}
    assert policies["mapping_d6"].expected_stack["augmented"] is False
    assert policies["bsac_d6"].expected_stack == {"links": True, "obs_delay": 3, "obs_jitter": 0, "action_delay": 3,
                                                  "action_jitter": 0, "initial": "zeros", "augmented": True,
                                                  "history": 6}


@pytest.mark.parametrize(
    "name, make, differing",
    [
        ("bsac_d6", lambda: make_env("bsac", DelayConfig(delay=4)), "action_delay', 'history', 'obs_delay"),
        ("bsac_d6", lambda: make_env("bsac", DelayConfig(delay=6, obs_delay=2)), "action_delay', 'obs_delay"),
        ("bsac_d6", lambda: make_env("bsac", DelayConfig(delay=6, obs_jitter=1, history=7)), "history', 'obs_jitter"),
        ("bsac_d6", lambda: make_env("bsac", DelayConfig(delay=6, initial="random")), "'initial'"),
        ("bsac_d6", lambda: make_env("mapping", DelayConfig(delay=6)), "augmented', 'history'"),
        ("bsac_d6", lambda: make_env("sac", DelayConfig(delay=6)), "action_delay"),
        ("sac_d6", lambda: make_env("bsac", DelayConfig(delay=6)), "'links'"),
        ("mapping_d6", lambda: make_env("bsac", DelayConfig(delay=6)), "augmented"),
    ],
)
def test_check_env_refuses_another_stack_naming_both(policies, name, make, differing):
    with pytest.raises(ValueError, match=rf"policy '{name}': env \{{.*\}}, policy \{{.*\}}.*differing: \[.*{differing}"):
        pretrained.check_env(policies[name], make())


def test_check_env_on_gymnasium_envs(policies):
    import gymnasium as gym

    p = policies["bsac_d6"]
    with pytest.raises(ValueError, match="'links'"):
        pretrained.check_env(p, gym.make("FreeFloating-v0"))  # no link at all
    with pytest.raises(ValueError, match="obs_delay"):
        pretrained.check_env(p, DelayWrapper(gym.make("FreeFloating-v0"), delay=6, obs_delay=1))
    pretrained.check_env(p, DelayWrapper(gym.make("FreeFloating-v0"), delay=6))
    pretrained.check_env(policies["sac_d6"], gym.make("FreeFloating-v0"))
    with pytest.raises(ValueError, match="of size 56, the env gives size 44"):
        pretrained.check_env(p, p.make_env(mode="fixed-base"))  # the right link, the wrong input


def test_check_env_allows_the_evaluation_scenarios(policies):
    p = policies["bsac_d6"]
    pretrained.check_env(p, p.make_env(transforms_before=[ObservationNoise(0.01)], obstacles=True))
    pretrained.check_env(p, p.make_gym_env(obstacles="beyond"))


def test_the_policy_acts_on_its_gymnasium_env(policies):
    p = policies["bsac_d6"]
    env = p.make_gym_env()
    captured = 0
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        for _ in range(250):
            obs, _, terminated, truncated, info = env.step(p.act(obs))
            if terminated or truncated:
                break
        captured += terminated and info["success"]
    assert captured == 2
    assert p.act(np.zeros((4, 56), np.float32)).shape == (4, 3)
    with pytest.raises(ValueError, match="size 37.*'augmented' of size 56"):
        p.act(np.zeros(37, np.float32))


def test_evaluate(policies):
    res = policies["bsac_d6"].evaluate(episodes=8, seed=0)
    assert res["episodes"] == 8 and res["success_rate"] >= 0.75


def test_bad_name_and_missing_files(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"name='bsac_d9' is not a shipped policy; allowed values: \['bsac_d6'"):
        pretrained.load("bsac_d9")
    with pytest.raises(FileNotFoundError, match=rf"{tmp_path}.*results/ of a source checkout.*TORCHRL_TELEOP_RESULTS"):
        pretrained.list_policies(root=tmp_path)
    monkeypatch.setenv("TORCHRL_TELEOP_RESULTS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="TORCHRL_TELEOP_RESULTS"):
        pretrained.load("bsac_d6")


# ---------------------------------------------------------------- model cards
SOURCES = ["results/README.md", "results/table_d6.md", "results/obstacles.md", "results/robustness/robustness.md"]


def _front_matter(text):
    m = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert m, "a model card starts with its yaml block"
    return yaml.safe_load(m.group(1)), text[: m.start()] + text[m.end():]


@pytest.mark.parametrize("name", NAMES)
def test_model_card_matches_the_file(policies, name):
    p = policies[name]
    head, body = _front_matter(p.card())
    assert head == pretrained._meta_summary(p)
    for section in ("**What it is.**", "**Training.**", "**Held-out results**", "**Known limits.**"):
        assert section in body


@pytest.mark.parametrize("name", NAMES)
def test_model_card_numbers_are_measured(name):
    """Every decimal number a card states appears in the results documents."""
    _, body = _front_matter(pretrained.card(name))
    # The training command is generated from the run's stored config (tests/docs/test_docs_commands.py).
    body = re.sub(r"<!-- training-command -->.*?<!-- /training-command -->", "", body, flags=re.S)
    sources = "\n".join((ROOT / s).read_text() for s in SOURCES)
    known = set(re.findall(r"\d+\.\d+", sources))
    stated = set(re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", body))
    assert stated, "a card states its results"
    assert stated <= known, f"numbers not in {SOURCES}: {sorted(stated - known)}"
