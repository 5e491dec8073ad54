"""Bad input without training: crafted policy files, YAML configs and run-folder links are
refused with one ValueError naming the file (before anything large is built); bad env,
wrapper and mask arguments name the argument and the allowed values."""

import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.env_factory import make_env
from torchrl_teleop.modules import make_actor
from torchrl_teleop.policies import load_policy, save_policy
from torchrl_teleop.trainers.run_folder import RunLock

IN_DIM = 37 + 6 * 3 + 1


@pytest.fixture(scope="module")
def policy_blob(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("pol") / "policy.pt"
    actor = make_actor("augmented", IN_DIM, FreeFloatingEnv().action_spec, hidden=(8, 8))
    save_policy(path, actor, algorithm="bsac", delay=DelayConfig(6), hidden=(8, 8), in_dim=IN_DIM, extra={"frames": 1})
    return torch.load(path, weights_only=True)


def _write(tmp_path, blob, name="policy.pt"):
    path = tmp_path / name
    torch.save(blob, path)
    return path


def _meta(blob, **changes):
    out = {**blob, "meta": {**blob["meta"]}}
    for k, v in changes.items():
        if v is KeyError:
            out["meta"].pop(k)
        else:
            out["meta"][k] = v
    return out


CRAFTED_META = {
    "algorithm unknown": dict(algorithm="ppo"),
    "algorithm unhashable": dict(algorithm=["bsac"]),
    "in_dim a string": dict(in_dim="56"),
    "in_dim negative": dict(in_dim=-3),
    "in_dim a bool": dict(in_dim=True),
    "hidden a number": dict(hidden=8),
    "hidden with a string": dict(hidden=[8, "8"]),
    "hidden empty": dict(hidden=[]),
    "delay a list": dict(delay=[6]),
    "delay with an unknown key": dict(delay={"delay": 6, "warp": 1}),
    "delay negative": dict(delay={"delay": -6}),
    "delay a string": dict(delay={"delay": "6"}),
    "delay missing": dict(delay=KeyError),
    "augmented policy without a delay": dict(delay=None),
}


@pytest.mark.parametrize("case", list(CRAFTED_META))
def test_crafted_policy_metadata_is_one_clear_error_naming_the_file(tmp_path, policy_blob, case):
    path = _write(tmp_path, _meta(policy_blob, **CRAFTED_META[case]))
    with pytest.raises(ValueError, match="policy.pt"):
        load_policy(path)


@pytest.mark.parametrize("case", ["not a dict", "a tensor on the meta device", "a non-tensor value", "empty"])
def test_crafted_policy_weights_are_one_clear_error_naming_the_file(tmp_path, policy_blob, case):
    sd = dict(policy_blob["state_dict"])
    first = next(iter(sd))
    if case == "not a dict":
        sd = [1, 2]
    elif case == "a tensor on the meta device":
        sd[first] = torch.empty(sd[first].shape, device="meta")
    elif case == "a non-tensor value":
        sd[first] = [0.0]
    else:
        sd = {}
    path = _write(tmp_path, {**policy_blob, "state_dict": sd})
    with pytest.raises(ValueError, match="policy.pt") as e:
        load_policy(path)
    if case == "a tensor on the meta device":
        assert "'meta' device" in str(e.value)


def test_policy_metadata_cannot_force_a_huge_network(tmp_path, policy_blob, monkeypatch):
    """The network is built only once the weights in the file match its metadata: a
    crafted hidden width never reaches make_actor (a few 100 kB file could ask for 160 GB)."""
    import torchrl_teleop.modules as modules

    real = modules.make_actor
    asked = []

    def guarded(in_key, in_dim, spec, hidden=(256, 256), **kw):
        asked.append((in_dim, tuple(hidden)))
        assert max(in_dim, *hidden) <= 4096, f"a network of in_dim {in_dim}, hidden {hidden} built from metadata"
        return real(in_key, in_dim, spec, hidden=hidden, **kw)

    monkeypatch.setattr(modules, "make_actor", guarded)
    for meta in (dict(hidden=[200_000, 200_000]), dict(in_dim=10**9)):
        with pytest.raises(ValueError, match="policy.pt.*do not fit"):
            load_policy(_write(tmp_path, _meta(policy_blob, **meta)))
    assert asked == []
    load_policy(_write(tmp_path, policy_blob))  # the file as written still loads
    assert asked == [(IN_DIM, (8, 8))]


@pytest.mark.parametrize("algorithm,delay", [("bsac", {"delay": 10**9}), ("bsac", {"delay": 6, "history": 10**9}),
                                             ("mapping", {"delay": 10**9}), ("mapping", {"delay": 6, "obs_jitter": 10**6})])
def test_policy_metadata_cannot_declare_a_huge_link(tmp_path, policy_blob, algorithm, delay):
    """A link's queues and the augmented state grow with the delay and history: a file may
    not declare more than MAX_LINK_STEPS, nor (augmented) more history than its input holds."""
    blob = _meta(policy_blob, algorithm=algorithm, delay=delay)
    if algorithm == "mapping":
        actor = make_actor("observation", 37, FreeFloatingEnv().action_spec, hidden=(8, 8))
        blob = {**_meta(blob, in_dim=37), "state_dict": actor.state_dict()}
    with pytest.raises(ValueError, match="policy.pt.*(delay|history)"):
        load_policy(_write(tmp_path, blob))


ALIASES = "\n".join(["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
                    + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 4)]
                    + ["algorithm: bsac"]) + "\n"


@pytest.mark.parametrize("text", [ALIASES, "algorithm: &alg bsac\nseed: 0\nrun: {out_dir: *alg}\n"])
def test_yaml_aliases_in_a_run_config_are_refused_before_expansion(tmp_path, text, monkeypatch):
    """Nested aliases expand exponentially (a 1 kB file, 9^7 nodes: minutes); they are
    refused from the token stream, before any expansion or schema check: the YAML is never
    composed (any composition, yaml's or OmegaConf's, fails this test)."""
    import yaml
    from omegaconf import OmegaConf
    from torchrl_teleop.trainers.config import load_run_config

    def composed(*a, **k):
        raise AssertionError("the YAML was composed before its aliases were refused")

    monkeypatch.setattr(yaml, "compose", composed)
    monkeypatch.setattr(yaml, "load", composed)
    monkeypatch.setattr(yaml, "safe_load", composed)
    monkeypatch.setattr(OmegaConf, "create", composed)
    (tmp_path / "config.yaml").write_text(text)
    with pytest.raises(ValueError, match=r"config.yaml uses YAML anchors or aliases"):
        load_run_config(tmp_path)


def test_an_oversized_or_far_linked_run_config_is_refused(tmp_path):
    from torchrl_teleop.trainers.config import load_run_config

    (tmp_path / "config.yaml").write_text("algorithm: bsac\n# " + "x" * (2 << 20) + "\n")
    with pytest.raises(ValueError, match="config.yaml is larger than"):
        load_run_config(tmp_path)
    (tmp_path / "config.yaml").write_text("algorithm: bsac\ndelay: {total: 1000000000}\n")
    with pytest.raises(ValueError, match=r"config.yaml: delay.total=1000000000 is outside \[0, 10000\]"):
        load_run_config(tmp_path)


def test_a_dangling_lock_link_creates_nothing_outside_the_run(tmp_path):
    run, outside = tmp_path / "run", tmp_path / "outside"
    run.mkdir()
    outside.mkdir()
    (run / ".lock").symlink_to(outside / "created")
    with pytest.raises(ValueError, match=r"\.lock is a symbolic link"):
        RunLock(run).acquire()
    assert not (outside / "created").exists()


@pytest.mark.parametrize("kwargs,name", [
    (dict(target_center=(float("nan"), 0.0, 1.0)), "target_center"),
    (dict(target_center=(0.0, float("inf"), 1.0)), "target_center"),
    (dict(target_half_range=(0.1, float("nan"), 0.0)), "target_half_range"),
    (dict(obstacles=[(float("nan"), 0.0, 0.0, 0.05)]), "obstacles"),
    (dict(obstacles=[(0.1, 0.0, 0.0, float("nan"))]), "obstacles"),
])
def test_free_floating_env_refuses_non_finite_geometry(kwargs, name):
    with pytest.raises(ValueError, match=f"{name}.*finite"):
        FreeFloatingEnv(**kwargs)


def test_set_base_mass_names_bad_env_ids():
    env = FreeFloatingEnv(num_envs=2, seed=0)
    for ids in ([5], [-1], [0.5]):
        with pytest.raises(ValueError, match="env_ids"):
            env.set_base_mass(30.0, env_ids=ids)
    with pytest.raises(ValueError, match="mass has 3 values for 1 env_ids"):
        env.set_base_mass([30.0, 40.0, 50.0], env_ids=[1])
    assert env.base_mass().tolist() == [60.0, 60.0]  # nothing changed
    env.set_base_mass(30.0, env_ids=[1])
    assert env.base_mass().tolist() == [60.0, 30.0]


def test_a_reset_mask_of_the_wrong_shape_is_named():
    env = FreeFloatingEnv(num_envs=4, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"'_reset' mask has shape \(4, 2\).*\(4,\)"):
        env.reset(TensorDict({"_reset": torch.ones(4, 2, dtype=torch.bool)}, [4]))
    stacked = make_env("bsac", DelayConfig(6), num_envs=4, seed=0)
    stacked.reset()
    t = stacked.transform[0]
    with pytest.raises(ValueError, match=r"reset mask .* has shape \(2,\).*batch size is \(4,\)"):
        t._reset_mask(TensorDict({"_reset": torch.ones(2, dtype=torch.bool)}, []), torch.Size([4]))


def test_delay_wrapper_seeds_are_integers_of_any_size():
    import gymnasium as gym

    from torchrl_teleop.envs.wrappers import DelayWrapper

    env = DelayWrapper(gym.make("torchrl_teleop.envs:FreeFloating-v0"), delay=6)
    for bad in (1.5, True, "3"):
        with pytest.raises(ValueError, match="seed=.*must be None or an integer"):
            env.reset(seed=bad)
    big, _ = env.reset(seed=2**70)  # the wrapped env takes it; so does the link's generator
    again, _ = env.reset(seed=2**70)
    np.testing.assert_array_equal(big, again)
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)


def test_run_threads_is_bounded_by_the_cores(tmp_path):
    from torchrl_teleop.trainers.config import compose_config, validate

    cfg = compose_config([f"run.threads={100_000}", f"run.out_dir={tmp_path / 'x'}"])
    with pytest.raises(ValueError, match=rf"run.threads=100000 .* allowed values: 1..{os.cpu_count()}"):
        validate(cfg)
    assert validate(compose_config([f"run.threads={os.cpu_count()}"]))


def test_a_deeply_nested_eval_json_is_one_clear_error(tmp_path):
    from torchrl_teleop.trainers.run_folder import read_json

    (tmp_path / "eval.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="eval.json is not valid JSON"):
        read_json(tmp_path / "eval.json")


def _guard_make_actor(monkeypatch):
    import torchrl_teleop.modules as modules

    real, asked = modules.make_actor, []

    def guarded(in_key, in_dim, spec, hidden=(256, 256), **kw):
        asked.append((in_dim, tuple(hidden)))
        assert max(in_dim, *hidden) <= 4096, f"a network of in_dim {in_dim}, hidden {hidden} built from a file"
        return real(in_key, in_dim, spec, hidden=hidden, **kw)

    monkeypatch.setattr(modules, "make_actor", guarded)
    return asked


@pytest.mark.parametrize("how", ["expanded", "shared storage", "overlapping strides"])
def test_weights_without_their_values_cannot_force_a_huge_network(tmp_path, policy_blob, monkeypatch, how):
    """A tensor that declares more values than the file stores (expanded to stride 0, views
    of one storage, overlapping strides) is refused before any network is built: a file of
    a few kB could otherwise declare 100,000-wide layers (40 GB)."""
    asked = _guard_make_actor(monkeypatch)
    H = 100_000
    dims = [IN_DIM, H, H, 6]
    sd = {}
    if how == "expanded":
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            sd[f"module.0.module.{2 * i}.weight"] = torch.zeros(1).expand(b, a)
            sd[f"module.0.module.{2 * i}.bias"] = torch.zeros(1).expand(b)
    else:
        H = 2000  # small enough to store once, and still far more once per tensor
        dims = [IN_DIM, H, H, 6]
        base = torch.zeros(H * H)
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            if how == "shared storage":
                w = base[: a * b].view(b, a)
            else:
                w = base.as_strided((b, a), (1, 1))
            sd[f"module.0.module.{2 * i}.weight"] = w
            sd[f"module.0.module.{2 * i}.bias"] = base[:b]
    path = _write(tmp_path, {**_meta(policy_blob, hidden=dims[1:-1]), "state_dict": sd})
    if how == "expanded":
        assert path.stat().st_size < 10_000
    with pytest.raises(ValueError, match=r"policy\.pt: the (tensor 'module\.0\.module\.0\.weight'|weights declare)") as e:
        load_policy(path)
    assert "own values" in str(e.value)
    assert asked == []


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_naming_the_file_and_the_tensor(tmp_path, policy_blob, value):
    sd = {k: v.clone() for k, v in policy_blob["state_dict"].items()}
    name = [k for k in sd if k.endswith("weight")][1]
    sd[name][0, 0] = value
    with pytest.raises(ValueError, match=rf"policy\.pt: the tensor {name!r} holds 1 non-finite value"):
        load_policy(_write(tmp_path, {**policy_blob, "state_dict": sd}))


@pytest.mark.parametrize("radius", [float("nan"), -1.0, 0.0])
def test_a_residual_policy_s_radius_is_checked_when_loaded(tmp_path, radius):
    """load_state_dict bypasses ResidualBox's constructor check; loading re-runs it."""
    actor = make_actor("augmented", IN_DIM, FreeFloatingEnv().action_spec, hidden=(8, 8), residual=True)
    path = tmp_path / "policy.pt"
    save_policy(path, actor, algorithm="rbsac", delay=DelayConfig(6), hidden=(8, 8), in_dim=IN_DIM)
    load_policy(path)  # as written: loads
    blob = torch.load(path, weights_only=True)
    key = next(k for k in blob["state_dict"] if k.endswith("radius"))
    blob["state_dict"][key] = torch.full_like(blob["state_dict"][key], radius)
    match = "non-finite" if radius != radius else "radius=.*must hold 3 finite numbers > 0"
    with pytest.raises(ValueError, match=rf"policy\.pt: .*{match}"):
        load_policy(_write(tmp_path, blob))
