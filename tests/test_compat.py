"""torchrl_teleop._compat: each shim over a torchrl (or dm_control) internal does what the library needs,
and where a shim carries a fallback for a torchrl that moved the name, the fallback agrees with torchrl."""

import warnings

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs import InitTracker
from torchrl.objectives.common import LossModule

from torchrl_teleop import _compat
from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss

GET_RESETS = {"torchrl": _compat.get_reset, "fallback": _compat._get_reset_fallback}
NORMALIZERS = {"torchrl": _compat.normalize_hydra_key, "fallback": _compat._normalize_hydra_key_fallback}


# ------------------------------------------------------------------ get_reset
@pytest.mark.parametrize("impl", GET_RESETS)
def test_get_reset_reads_the_mask_in_the_batch_shape(impl):
    get_reset = GET_RESETS[impl]
    mask = torch.tensor([[True], [False], [True]])
    td = TensorDict({"_reset": mask}, [3])
    out = get_reset("_reset", td)
    assert out.dtype == torch.bool and out.shape == (3,)
    assert out.tolist() == [True, False, True]
    # an already batch-shaped mask comes back as it is
    assert get_reset("_reset", TensorDict({"_reset": mask.squeeze(-1)}, [3])).tolist() == [True, False, True]


@pytest.mark.parametrize("impl", GET_RESETS)
def test_get_reset_without_the_key_resets_every_env(impl):
    out = GET_RESETS[impl]("_reset", TensorDict({"x": torch.zeros(2, 4, 1)}, [2, 4]))
    assert out.dtype == torch.bool and out.shape == (2, 4) and bool(out.all())


@pytest.mark.parametrize("impl", GET_RESETS)
def test_get_reset_of_a_nested_key_takes_its_parents_batch_and_any_over_the_rest(impl):
    # agents' reset flags (2 envs, 3 agents, 2 flags each): an agent is reset if any of its flags is
    flags = torch.zeros(2, 3, 2, dtype=torch.bool)
    flags[0, 1, 1] = True
    flags[1, 2, 0] = True
    td = TensorDict({"agents": TensorDict({"_reset": flags}, [2, 3])}, [2])
    out = GET_RESETS[impl](("agents", "_reset"), td)
    assert out.shape == (2, 3)
    assert out.tolist() == [[False, True, False], [False, False, True]]


def test_get_reset_fallback_matches_torchrl():
    g = torch.Generator().manual_seed(0)
    for shape, batch in (((4, 1), [4]), ((2, 3, 1), [2, 3]), ((5,), [5])):
        td = TensorDict({"_reset": torch.rand(shape, generator=g) > 0.5}, batch)
        assert torch.equal(_compat.get_reset("_reset", td), _compat._get_reset_fallback("_reset", td))


def test_library_resets_go_through_the_shim():
    from torchrl_teleop.transforms import _common, fault_base

    assert _common.get_reset is _compat.get_reset and fault_base.get_reset is _compat.get_reset


# ------------------------------------------------------------------ FORWARD_NOT_IMPLEMENTED
def test_forward_not_implemented_is_torchrls_message():
    # torchrl's own transform raises exactly the shim's message when used outside an env
    with pytest.raises(NotImplementedError) as info:
        InitTracker().forward(TensorDict({}, []))
    assert str(info.value) == _compat.FORWARD_NOT_IMPLEMENTED.format("InitTracker")


def test_forward_not_implemented_names_our_transform():
    from torchrl_teleop.transforms import ActionDelay

    with pytest.raises(RuntimeError) as info:
        ActionDelay(2).reset_key  # noqa: B018 (no parent env to read it from)
    assert str(info.value) == _compat.FORWARD_NOT_IMPLEMENTED.format("ActionDelay")
    assert "ActionDelay" in str(info.value)


# ------------------------------------------------------------------ Hydra keys
@pytest.mark.parametrize("impl", NORMALIZERS)
def test_normalize_hydra_key(impl):
    norm = NORMALIZERS[impl]
    cfg = OmegaConf.create({"two": ["agents", "action"], "one": ["action"], "flat": "action"})
    assert norm(cfg.two) == ("agents", "action") and isinstance(norm(cfg.two), tuple)
    assert norm(cfg.one) == "action"
    assert norm(cfg.flat) == "action"
    assert norm(["next", "reward"]) == ("next", "reward")
    assert norm(("next", "reward")) == ("next", "reward")
    assert norm(None) is None


def test_normalize_hydra_keys_maps_each_element():
    cfg = OmegaConf.create({"in_keys": [["agents", "observation"], "reward", ["done"]]})
    assert _compat.normalize_hydra_keys(cfg.in_keys) == [("agents", "observation"), "reward", "done"]
    assert _compat.normalize_hydra_keys(["next", "reward"]) == ["next", "reward"]  # two keys, not one
    assert _compat.normalize_hydra_keys(None) is None


def test_config_keys_go_through_the_shim():
    from hydra.utils import instantiate

    from torchrl_teleop import configs

    assert configs.normalize_hydra_key is _compat.normalize_hydra_key
    delay = instantiate(configs.ActionDelayConfig(delay=2, action_key=["agents", "action"]))
    assert delay.action_key == ("agents", "action")


# ------------------------------------------------------------------ target updater registry
def _bsac_loss():
    spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
    return BSACLoss(make_actor("augmented", 4, spec, hidden=(8,)), make_critic(3, 2, hidden=(8,)))


def _target_warnings(loss) -> list:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        loss.target_qvalue_network_params  # noqa: B018 (torchrl warns here without an updater)
    return [w for w in caught if issubclass(w.category, UserWarning)]


def test_set_target_updater_switches_torchrls_warning():
    loss = _bsac_loss()
    assert _target_warnings(loss), "a target without an updater must warn (torchrl's TARGET_NET_WARNING)"
    _compat.set_target_updater(loss, "qvalue_network", True)
    assert _target_warnings(loss) == []
    assert loss._has_update_associated["qvalue_network"] is True
    _compat.set_target_updater(loss, "qvalue_network", False)
    assert _target_warnings(loss)
    loss.declare_target_updater()  # the library's way goes through the shim
    assert _target_warnings(loss) == []


def test_set_target_updater_errors():
    with pytest.raises(ValueError, match="has_updater must be True or False"):
        _compat.set_target_updater(_bsac_loss(), "qvalue_network", 1)
    with pytest.raises(RuntimeError, match="_has_update_associated"):
        _compat.set_target_updater(torch.nn.Linear(2, 2), "qvalue_network", True)


# ------------------------------------------------------------------ LossModule's cache
def test_loss_cache_prefix_is_dropped_on_to():
    class Loss(LossModule):
        pass

    loss = Loss()
    loss.__dict__[_compat.LOSS_CACHE_PREFIX + "_stuff"] = 1
    loss.__dict__["_kept"] = 2
    loss.to(torch.float64)
    assert _compat.LOSS_CACHE_PREFIX + "_stuff" not in loss.__dict__ and loss.__dict__["_kept"] == 2


def test_bsac_param_list_cache_follows_the_module():
    loss = _bsac_loss()
    online, target = loss.critic_param_lists()
    assert online[0].dtype == torch.float32
    loss.double()
    online, target = loss.critic_param_lists()
    assert online[0].dtype == target[0].dtype == torch.float64
    assert online[0] is next(loss.qvalue_network.parameters())


# ------------------------------------------------------------------ dm_control's step limit
def test_dm_control_step_limit_reads_a_real_env():
    pytest.importorskip("dm_control")
    from torchrl.envs import DMControlEnv

    env = DMControlEnv("cartpole", "swingup")
    try:
        assert _compat.dm_control_step_limit(env) == 1000  # 10 s at a 0.01 s control step
    finally:
        env.close()
    env = DMControlEnv("cartpole", "swingup", time_limit=2)
    try:
        assert _compat.dm_control_step_limit(env) == 200
    finally:
        env.close()


def test_dm_control_step_limit_refuses_other_envs():
    from torchrl.envs import GymEnv

    env = GymEnv("Pendulum-v1")
    try:
        with pytest.raises(RuntimeError, match="cannot read the step limit of GymEnv"):
            _compat.dm_control_step_limit(env)
    finally:
        env.close()
