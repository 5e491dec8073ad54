"""Hydra configs of the components: the constructors' arguments and defaults, registered
in torchrl's ConfigStore groups, and the full BSAC stack instantiated from YAML."""

import dataclasses
import inspect

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.trainers.algorithms.configs import ComposeConfig, TransformedEnvConfig

from torchrl_teleop import configs as C
from torchrl_teleop import envs, pretrained, transforms
from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.objectives import NO_KEY, BSACLoss

# config -> the constructor it configures, and the fields that are the config's own
PARITY = [
    (C.FreeFloatingEnvConfig, FreeFloatingEnv, set()),
    (C.ObservationDelayConfig, transforms.ObservationDelay, set()),
    (C.ActionDelayConfig, transforms.ActionDelay, set()),
    (C.AugmentStateConfig, transforms.AugmentState, set()),
    (C.BaseMassConfig, envs.BaseMass, set()),
    (C.BaseMassDecayConfig, envs.BaseMassDecay, set()),
    (C.PeriodicJointFailureConfig, transforms.PeriodicJointFailure, set()),
    (C.RandomJointFailureConfig, transforms.RandomJointFailure, set()),
    (C.ActionNoiseConfig, transforms.ActionNoise, set()),
    (C.ObservationNoiseConfig, transforms.ObservationNoise, set()),
    (C.PacketLossConfig, transforms.PacketLoss, set()),
    (C.CommInterruptionConfig, transforms.CommInterruption, set()),
    (C.BSACLossConfig, BSACLoss, {"algorithm", "actor_network", "qvalue_network"}),
]


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


@pytest.mark.parametrize("cfg_cls, target, own", PARITY, ids=lambda x: getattr(x, "__name__", ""))
def test_fields_are_constructor_arguments_with_the_same_defaults(cfg_cls, target, own):
    params = inspect.signature(target.__init__).parameters
    fields = {f.name: f for f in dataclasses.fields(cfg_cls) if not f.name.startswith("_")}
    if cfg_cls is C.FreeFloatingEnvConfig:
        assert set(fields) == set(params) - {"self"}  # every env argument
    for name, f in fields.items():
        if name in own:
            continue
        assert name in params, f"{cfg_cls.__name__}.{name} is not an argument of {target.__name__}"
        want = params[name].default
        got = _default(f)
        if got == "???" or got is dataclasses.MISSING:  # omegaconf MISSING: a required argument
            assert want is inspect.Parameter.empty, name
        elif isinstance(want, tuple):
            assert tuple(got) == want, name
        else:
            assert got == want or (got is None and want is None), name


def test_registered_in_torchrl_groups():
    from hydra.core.config_store import ConfigStore

    repo = ConfigStore.instance().repo
    for group, nodes in C._REGISTRY.items():
        for name in nodes:
            assert f"{name}.yaml" in repo[group], (group, name)
    assert "sac.yaml" in repo["loss"] and "transformed_env.yaml" in repo["env"]  # torchrl's own, beside ours


@pytest.fixture
def hydra_dir(tmp_path):
    GlobalHydra.instance().clear()
    yield tmp_path
    GlobalHydra.instance().clear()


BSAC_YAML = """\
defaults:
  - /env@env: transformed_env
  - /env@env.base_env: free_floating
  - /transform@env.transform: delay_stack
  - /model@actor: bsac_actor
  - /network@critic: bsac_critic
  - /loss@loss: bsac
  - _self_

env:
  base_env:
    num_envs: 4
    seed: 0
  transform:
    algorithm: bsac
    delay: 6
actor:
  in_dim: 56        # 37 held + 6 x 3 commands + age
  hidden: [32, 32]
critic:
  in_dim: 37        # the belief
  hidden: [32, 32]
loss:
  algorithm: bsac
  gamma: 0.95
"""


def test_the_bsac_stack_from_yaml(hydra_dir):
    (hydra_dir / "bsac.yaml").write_text(BSAC_YAML)
    with initialize_config_dir(config_dir=str(hydra_dir), version_base=None):
        cfg = compose(config_name="bsac", overrides=["env.transform.obs_delay=2"])
    env = instantiate(cfg.env)
    assert pretrained.delay_stack(env) == {"links": True, "obs_delay": 2, "obs_jitter": 0, "action_delay": 4,
                                           "action_jitter": 0, "initial": "zeros", "augmented": True, "history": 6}
    actor, critic = instantiate(cfg.actor), instantiate(cfg.critic)
    loss = instantiate(cfg.loss, actor_network=actor, qvalue_network=critic)
    assert isinstance(loss, BSACLoss) and loss.tensor_keys.belief == "belief"
    assert float(loss.gamma) == pytest.approx(0.95)
    torch.manual_seed(0)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = env.rollout(10, actor).reshape(-1)
    out = loss(batch)
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    for net in (actor, critic):  # the loss trains the modules it was given
        grads = [p.grad for p in net.parameters() if p.grad is not None]
        assert grads and any(g.abs().sum() > 0 for g in grads)


def test_the_stack_with_faults_round_trips_through_yaml():
    cfg = TransformedEnvConfig(
        base_env=C.FreeFloatingEnvConfig(num_envs=2, seed=1, obstacles="side", C_obs=-5.0),
        transform=ComposeConfig(transforms=[
            C.ObservationNoiseConfig(std=0.01),
            C.BaseMassConfig(mass=30.0),
            C.ObservationDelayConfig(delay=2, jitter=1, loss_prob=0.2),
            C.ActionDelayConfig(delay=3, jitter=1, initial="random"),
            C.AugmentStateConfig(),
            C.PeriodicJointFailureConfig(duration=5, joints=[0, 2]),
            C.PacketLossConfig(prob=0.1),
        ]),
    )
    text = OmegaConf.to_yaml(OmegaConf.structured(cfg))
    env = instantiate(OmegaConf.create(text))
    assert pretrained.delay_stack(env) == {"links": True, "obs_delay": 2, "obs_jitter": 1, "action_delay": 3,
                                           "action_jitter": 1, "initial": "random", "augmented": True, "history": 7}
    assert env.base_env.cfg.obstacles and env.base_env.cfg.reward.C_obs == -5.0
    ts = list(env.transform)
    assert isinstance(ts[5], transforms.PeriodicJointFailure) and list(ts[5].joints) == [0, 2]
    td = env.rollout(5)
    assert td["next", "augmented"].shape == (2, 5, 37 + 7 * 3 + 1)
    assert torch.allclose(env.base_env.base_mass(), torch.tensor(30.0))


def test_one_group_by_name_with_overrides(hydra_dir):
    with initialize_config_dir(config_dir=str(hydra_dir), version_base=None):
        cfg = compose(overrides=["+transform=observation_delay", "transform.delay=2", "transform.jitter=3",
                                 "transform.in_keys=[observation]"])
    t = instantiate(cfg.transform)
    assert isinstance(t, transforms.ObservationDelay) and t.delay == 2 and t.jitter.high == 3
    assert t.in_keys == ["observation"]


def test_required_arguments_and_bad_values():
    from omegaconf.errors import MissingMandatoryValue

    with pytest.raises(MissingMandatoryValue):
        instantiate(OmegaConf.structured(C.ObservationDelayConfig()))
    with pytest.raises(Exception, match="initial"):
        instantiate(OmegaConf.structured(C.ActionDelayConfig(delay=1, initial="last")))
    actor = instantiate(OmegaConf.structured(C.BSACActorConfig(in_dim=37, in_keys=["observation"], hidden=[8])))
    critic = instantiate(OmegaConf.structured(C.BSACCriticConfig(in_dim=37, hidden=[8])))
    with pytest.raises(Exception, match="algorithm.*bsac"):
        instantiate(OmegaConf.structured(C.BSACLossConfig(algorithm="td3")), actor_network=actor, qvalue_network=critic)
    loss = instantiate(OmegaConf.structured(C.BSACLossConfig(algorithm="sac")), actor_network=actor,
                       qvalue_network=critic)
    assert loss.tensor_keys.actor_input == "observation" and loss.tensor_keys.valid is NO_KEY
    assert loss.tensor_keys.applied_action is NO_KEY and ("next", "applied_valid") not in loss.in_keys


def test_actor_action_box():
    actor = instantiate(OmegaConf.structured(C.BSACActorConfig(in_dim=5, in_keys=["x"], hidden=[8])))
    assert torch.equal(actor.spec["action"].space.high, torch.full((3,), 0.5))  # FreeFloating's torque limits
    actor = instantiate(OmegaConf.structured(C.BSACActorConfig(in_dim=5, in_keys=["x"], hidden=[8], action_dim=2,
                                                               action_low=-2.0, action_high=[1.0, 3.0])))
    assert torch.equal(actor.spec["action"].space.high, torch.tensor([1.0, 3.0]))
    with pytest.raises(Exception, match="give both or neither"):
        instantiate(OmegaConf.structured(C.BSACActorConfig(in_dim=5, action_low=-1.0)))
    with pytest.raises(Exception, match="in_keys=.*exactly one key"):
        instantiate(OmegaConf.structured(C.BSACActorConfig(in_dim=5, in_keys=["a", "b"])))


def test_link_schemas_are_delay_config():
    """The recipe's delay section and the Hydra delay_stack config are DelayConfig's fields
    (names, types, defaults), the recipe renaming only delay -> total and obs_delay -> obs;
    and a section turns into the DelayConfig it describes."""
    import dataclasses

    from torchrl_teleop.trainers.config import RECIPE_DELAY_NAMES, DelaySection, compose_config, delay_config

    from torchrl_teleop.trainers.components import DelayStackConfig
    from torchrl_teleop.env_factory import DelayConfig, delay_fields

    lib = delay_fields()
    assert [n for n, _, _ in lib] == [f.name for f in dataclasses.fields(DelayConfig)]
    stack = [(f.name, f.default) for f in dataclasses.fields(DelayStackConfig)]
    assert stack[0] == ("algorithm", "bsac") and stack[-1][0] == "_target_"
    assert stack[1:-1] == [(n, d) for n, _, d in lib]
    section = [(f.name, f.default) for f in dataclasses.fields(DelaySection)]
    assert section == [(RECIPE_DELAY_NAMES.get(n, n), d) for n, _, d in lib]
    assert RECIPE_DELAY_NAMES == {"delay": "total", "obs_delay": "obs"}
    cfg = compose_config(["delay=r-4", "delay.history=9", "delay.initial=random", "delay.age_scale=history"])
    assert delay_config(cfg) == DelayConfig(4, 2, obs_jitter=2, initial="random", history=9, age_scale="history")
