"""One owner for each fact of the package: FreeFloating's defaults (envs._config.SimConfig),
the predictive controller's gains (modules.controllers.PREDICTIVE_GAINS), the held-out
seed (scenarios.HELD_OUT_SEED) and the naming and parsing of links (scenarios). Each test
fails when a second copy of its fact is written, or when a reader stops reading the owner."""

import ast
import dataclasses
import inspect
import json
import math
import re
from pathlib import Path

import pytest
from omegaconf import OmegaConf

import torchrl_teleop
from torchrl_teleop import envs, scenarios
from torchrl_teleop.envs import FreeFloatingEnv, RewardWeights, SimConfig
from torchrl_teleop.modules.controllers import (
    PREDICTIVE_GAINS,
    PredictiveMPC,
    RobotModel,
)

PACKAGE = Path(torchrl_teleop.__file__).resolve().parent
REPO = PACKAGE.parent

#: FreeFloatingEnv's own arguments (TorchRL's side: the batch, the obstacle shorthand, the
#: seed, the device) and their defaults; every other argument is a SimConfig setting.
ENV_ONLY = {"num_envs": None, "obstacles": False, "seed": None, "device": "cpu"}


def _sources():
    return sorted(PACKAGE.rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(PACKAGE).as_posix()


def _env_params():
    return [p for p in inspect.signature(FreeFloatingEnv.__init__).parameters.values() if p.name != "self"]


def _owner_default(name):
    owner = SimConfig()
    return getattr(owner.reward, name) if name in {f.name for f in dataclasses.fields(RewardWeights)} else getattr(owner, name)


# ================================================================ FreeFloating's defaults
def test_simconfig_holds_the_papers_values():
    """The owner's values (Section IV-A and Eq. 7-10): a changed default changes the learning."""
    cfg = SimConfig()
    assert (cfg.mode, cfg.num_envs, cfg.frame_skip, cfg.timestep, cfg.integrator) == ("free-floating", 1, 10, 0.004, "RK4")
    assert (cfg.max_episode_steps, cfg.success_threshold) == (250, 0.05)
    assert cfg.target_center == (-0.25, -0.75, 1.0) and cfg.target_half_range == (0.15, 0.15, 0.0)
    assert cfg.q_noise == math.pi / 6 and cfg.qvel_noise == 0.005
    assert (cfg.obstacles, cfg.obstacle_clearance, cfg.terminate_on_collision, cfg.physics_threads) == ((), 0.02, False, 1)
    assert dataclasses.asdict(cfg.reward) == {"w1": -1.0, "w2": -0.1, "w3": -0.1, "w4": -0.1, "C": 100.0, "C_obs": -1.0,
                                              "w_time": 0.0}


def test_env_signature_defaults_are_the_owners():
    params = _env_params()
    assert [p.name for p in params][:2] == ["mode", "num_envs"]
    sim_fields = {f.name for f in dataclasses.fields(SimConfig)} - {"num_envs", "obstacles", "reward"}
    reward_fields = {f.name for f in dataclasses.fields(RewardWeights)}
    assert {p.name for p in params} == sim_fields | reward_fields | set(ENV_ONLY)
    for p in params:
        expected = ENV_ONLY[p.name] if p.name in ENV_ONLY else _owner_default(p.name)
        assert p.default == expected and type(p.default) is type(expected), p.name


def test_env_signature_writes_no_default_of_its_own():
    """FreeFloatingEnv.__init__'s defaults read SimConfig (``_DEFAULT.<name>``,
    ``_DEFAULT.reward.<name>``): a literal there is a second copy."""
    tree = ast.parse((PACKAGE / "envs" / "free_floating.py").read_text())
    init = next(n for c in ast.walk(tree) if isinstance(c, ast.ClassDef) and c.name == "FreeFloatingEnv"
                for n in c.body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
    args = init.args.args[1:] + init.args.kwonlyargs
    defaults = dict(zip([a.arg for a in init.args.args[1:]][-len(init.args.defaults):], init.args.defaults))
    defaults.update({a.arg: d for a, d in zip(init.args.kwonlyargs, init.args.kw_defaults)})
    assert len(defaults) == len(args)
    for name, node in defaults.items():
        if name in ENV_ONLY:
            assert isinstance(node, ast.Constant) and node.value == ENV_ONLY[name], name
            continue
        text = ast.unparse(node)
        assert text in (f"_DEFAULT.{name}", f"_DEFAULT.reward.{name}"), f"{name}={text}: read it from SimConfig"


def test_hydra_config_is_the_env_signature():
    """FreeFloatingEnvConfig's fields are the constructor's arguments, in order, with the
    owner's defaults (sequences as lists), and no class body writes them out."""
    from torchrl_teleop.trainers.components import FreeFloatingEnvConfig

    own = [f for f in dataclasses.fields(FreeFloatingEnvConfig) if f.name not in ("_partial_", "_target_")]
    params = _env_params()
    assert [f.name for f in own] == [p.name for p in params]
    for f, p in zip(own, params):
        value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        expected = list(p.default) if isinstance(p.default, tuple) else p.default
        assert value == expected and type(value) is type(expected), f.name
    node = OmegaConf.structured(FreeFloatingEnvConfig)
    assert node.max_episode_steps == SimConfig().max_episode_steps and node.target_center == list(SimConfig().target_center)
    tree = ast.parse((PACKAGE / "trainers" / "components.py").read_text())
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == "FreeFloatingEnvConfig"]


def test_other_readers_of_the_defaults():
    """The robot model, the MPC's capture distance and the Gymnasium horizon read SimConfig."""
    owner = SimConfig()
    model = inspect.signature(RobotModel).parameters
    for name in ("mode", "frame_skip", "timestep", "integrator"):
        assert model[name].default == getattr(owner, name), name
    assert inspect.signature(PredictiveMPC).parameters["success_threshold"].default == owner.success_threshold
    import gymnasium as gym

    assert envs.GYM_MAX_EPISODE_STEPS == owner.max_episode_steps == gym.spec(envs.GYM_ID).max_episode_steps
    for path, needle in ((PACKAGE / "envs" / "__init__.py", "= 250"),
                         (PACKAGE / "modules" / "controllers.py", "frame_skip: int = 10"),
                         (PACKAGE / "modules" / "controllers.py", "success_threshold: float = 0.05")):
        assert needle not in path.read_text(), f"{_rel(path)}: {needle!r} is a second copy of a SimConfig default"


# ================================================================ the predictive controller's gains
def test_predictive_gains_are_the_tuned_ones():
    tuning = json.loads((REPO / "results" / "classical" / "tuning.json").read_text())
    chosen = tuning["gains"]["predictive"]
    assert PREDICTIVE_GAINS == {k: float(v) for k, v in chosen.items()}
    from torchrl_teleop.env_factory import RESIDUAL_BASE_GAINS

    assert RESIDUAL_BASE_GAINS is PREDICTIVE_GAINS


def _gain_dicts(path: Path):
    """The dict literals of ``path`` whose keys are a reaching law's (gain, vmax, kd) and
    whose values are numbers."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Dict) and all(isinstance(k, ast.Constant) for k in node.keys)
                and {k.value for k in node.keys} == {"gain", "vmax", "kd"}
                and all(isinstance(v, (ast.Constant, ast.UnaryOp)) for v in node.values)):
            out.append((node.lineno, ast.literal_eval(node)))
    return out


def test_predictive_gains_are_written_once():
    """Only modules.controllers writes the gains."""
    copies = {_rel(p): _gain_dicts(p) for p in _sources()}
    assert [g for _, g in copies.pop("modules/controllers.py")] == [PREDICTIVE_GAINS]
    assert not {k: v for k, v in copies.items() if v}, "read modules.controllers.PREDICTIVE_GAINS instead"


# ================================================================ the held-out seed
def test_held_out_seed_is_read_from_scenarios():
    from torchrl_teleop.trainers.config import EvalSection, TrainConfig

    assert scenarios.HELD_OUT_SEED == 31337
    assert EvalSection().final_seed == scenarios.HELD_OUT_SEED
    assert OmegaConf.structured(TrainConfig).eval.final_seed == scenarios.HELD_OUT_SEED


def test_no_literal_held_out_seed_outside_scenarios():
    pattern = re.compile(r"(?<![\d_])31_?337(?![\d_])")
    hits = [f"{_rel(p)}:{i}" for p in _sources() if _rel(p) != "scenarios.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert not hits, f"use torchrl_teleop.scenarios.HELD_OUT_SEED: {hits}"


# ================================================================ the names of links
LINKS = [
    {"delay": 6}, {"delay": 32, "obs_jitter": 16}, {"delay": 6, "obs_delay": 2, "obs_jitter": 1},
    {"delay": 9, "obs_delay": 5}, {"delay": 6, "initial": "random"}, {"delay": 6, "history": 12},
    {"delay": 6, "history": 9, "age_scale": "history"}, {"delay": 4, "obs_jitter": 2, "action_jitter": 1, "history": 8},
]


@pytest.mark.parametrize("fields", LINKS, ids=lambda f: "-".join(f"{k}{v}" for k, v in f.items()))
def test_recipe_names_a_link_as_scenarios_does(fields):
    from torchrl_teleop.env_factory import DelayConfig
    from torchrl_teleop.trainers.config import (
        delay_config,
        delay_section,
        scenario_name,
    )

    link = DelayConfig(**fields)
    cfg = OmegaConf.create({"algorithm": "bsac", "delay": OmegaConf.structured(delay_section(link))})
    assert delay_config(cfg) == link
    assert scenario_name(cfg) == scenarios.scenario_name(link)


def test_recipe_scenarios_are_the_parsed_links():
    from torchrl_teleop.trainers.config import SCENARIO_DELAYS, delay_section, scenario

    for d in SCENARIO_DELAYS:
        for kind in ("c", "r"):
            section = scenario(kind, d)
            assert section == delay_section(scenarios.scenario(f"{kind}-{d}"))
            assert section.obs is None and section.obs_jitter == (d // 2 if kind == "r" else 0)
    with pytest.raises(ValueError, match="is not a link"):  # the one parser's error
        scenario("x", 3)
    with pytest.raises(ValueError, match="needs an even d"):
        scenario("r", 3)


def test_links_are_named_and_parsed_in_scenarios_only():
    """No module but scenarios.py spells a link's name out or parses one."""
    spelled = re.compile(r"-o\{|-jo\{|-ja\{|-K\{|-ageK|\[cr\]-|\(\[cr\]\)")
    hits = [f"{_rel(p)}:{i}" for p in _sources() if _rel(p) != "scenarios.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if spelled.search(line)]
    assert not hits, f"name or parse links with torchrl_teleop.scenarios: {hits}"


def test_recipe_names_stay_importable():
    from torchrl_teleop.scenarios import link_name, parse_scenario  # noqa: F401
    from torchrl_teleop.scenarios import scenario as link_of  # noqa: F401
    from torchrl_teleop.trainers.config import run_dir, scenario, scenario_name  # noqa: F401
