"""The key handling BSACLoss, ADSACLoss and VDPOLoss share (KeyedLoss): torchrl's set_keys
semantics (None restores a key's default), NO_KEY switching the optional keys off, the
deprecated set_keys(valid=None) / set_keys(applied_action=None), and the in_keys each loss lists."""

from __future__ import annotations

import copy
import pickle
import warnings
from dataclasses import fields

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import NO_KEY, ADSACLoss, BSACLoss, VDPOLoss, bsac_keys
from torchrl_teleop.objectives.inner_sac import InnerSACLoss
from torchrl_teleop.objectives.keyed import KeyedLoss

N_OBS, N_X, N_ACT, HIDDEN, BATCH = 5, 7, 2, (16, 16), 10
SPEC = Bounded(-torch.ones(N_ACT), torch.ones(N_ACT), (N_ACT,))


def _bsac():
    return BSACLoss(make_actor("augmented", N_X, SPEC, HIDDEN), make_critic(N_OBS, N_ACT, HIDDEN))


def _adsac():
    return ADSACLoss(make_actor("augmented", N_X, SPEC, HIDDEN), make_actor("belief", N_OBS, SPEC, HIDDEN),
                     make_critic(N_OBS, N_ACT, HIDDEN))


def _vdpo():
    return VDPOLoss(make_actor("augmented", N_X, SPEC, HIDDEN), make_actor("belief", N_OBS, SPEC, HIDDEN),
                    make_critic(N_OBS, N_ACT, HIDDEN))


MAKERS = {"bsac": _bsac, "adsac": _adsac, "vdpo": _vdpo}
NOISE_ROWS = {"bsac": 2, "adsac": 3, "vdpo": 2}


def _loss(name):
    torch.manual_seed(0)
    return MAKERS[name]()


def _td(seed=1, invalid=(2, 7)):
    g = torch.Generator().manual_seed(seed)
    valid = torch.ones(BATCH, 1, dtype=torch.bool)
    valid[list(invalid)] = False
    return TensorDict({
        "belief": torch.randn(BATCH, N_OBS, generator=g),
        "action": torch.rand(BATCH, N_ACT, generator=g) * 2 - 1,
        ("next", "belief"): torch.randn(BATCH, N_OBS, generator=g),
        ("next", "decision_augmented"): torch.randn(BATCH, N_X, generator=g),
        ("next", "decision_next_augmented"): torch.randn(BATCH, N_X, generator=g),
        ("next", "applied_action"): torch.rand(BATCH, N_ACT, generator=g) * 2 - 1,
        ("next", "applied_valid"): valid,
        ("next", "reward"): torch.randn(BATCH, 1, generator=g),
        ("next", "done"): torch.zeros(BATCH, 1, dtype=torch.bool),
        ("next", "terminated"): torch.zeros(BATCH, 1, dtype=torch.bool),
    }, [BATCH])


def _losses(loss, name, td):
    noise = torch.randn(NOISE_ROWS[name], BATCH, N_ACT, generator=torch.Generator().manual_seed(3))
    out = loss(td.clone(), noise=noise)
    return {k: v.detach() for k, v in out.items() if k.startswith("loss_")}


def _no_warning(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def _assert_differ(a, b):
    assert any(not torch.equal(a[k], b[k]) for k in a)


# ------------------------------------------------------------------ one base for all three
@pytest.mark.parametrize("name", MAKERS)
def test_the_three_losses_share_one_key_base(name):
    loss = _loss(name)
    assert isinstance(loss, KeyedLoss)
    assert type(loss).set_keys is KeyedLoss.set_keys and type(loss)._get is KeyedLoss._get
    if name != "bsac":
        assert isinstance(loss, InnerSACLoss)
        assert type(loss)._setup_inner_sac is InnerSACLoss._setup_inner_sac
        assert type(loss._sac) is BSACLoss


SHARED_KEYS = ("action", "applied_action", "reward", "done", "terminated", "valid", "priority")


@pytest.mark.parametrize("cls", [BSACLoss, ADSACLoss, VDPOLoss])
def test_the_shared_keys_are_declared_once(cls):
    assert issubclass(cls._AcceptedKeys, KeyedLoss._AcceptedKeys) and cls.default_keys is cls._AcceptedKeys
    assert [f.name for f in fields(KeyedLoss._AcceptedKeys)] == list(SHARED_KEYS)
    own = cls._AcceptedKeys.__dict__.get("__annotations__", {})
    assert not set(own) & set(SHARED_KEYS), f"{cls.__name__} redeclares {set(own) & set(SHARED_KEYS)}"
    assert set(KeyedLoss.NEXT_KEYS) <= set(cls.NEXT_KEYS)
    defaults = cls._AcceptedKeys()
    assert (defaults.action, defaults.applied_action, defaults.valid) == ("action", "applied_action", "applied_valid")


# ------------------------------------------------------------------ None restores the default
@pytest.mark.parametrize("name", MAKERS)
def test_none_restores_the_default_of_every_key(name):
    loss = _loss(name)
    defaults = loss.default_keys()
    for f in fields(loss._AcceptedKeys):
        _no_warning(loss.set_keys, **{f.name: "other"})
        assert getattr(loss.tensor_keys, f.name) == "other"
        if f.name in ("valid", "applied_action"):  # None still switches these off (deprecated), tested below
            loss.set_keys(**{f.name: getattr(defaults, f.name)})
        else:
            _no_warning(loss.set_keys, **{f.name: None})
        assert getattr(loss.tensor_keys, f.name) == getattr(defaults, f.name), f.name
    # after the resets, the default in_keys again
    assert loss.in_keys == _loss(name).in_keys


@pytest.mark.parametrize("name", ["bsac", "vdpo"])
def test_none_restores_the_discount_default_which_is_off(name):
    loss = _loss(name)
    assert loss.tensor_keys.discount is NO_KEY and "discount" not in loss.in_keys
    loss.set_keys(discount="discount")
    assert "discount" in loss.in_keys
    _no_warning(loss.set_keys, discount=None)
    assert loss.tensor_keys.discount is NO_KEY and "discount" not in loss.in_keys
    td = _td()
    _assert_same(_losses(loss, name, td), _losses(_loss(name), name, td))


def test_none_restores_a_renamed_key_and_the_loss_reads_it_again():
    loss = _loss("bsac")
    td = _td()
    base = _losses(loss, "bsac", td)
    loss.set_keys(reward="cost")
    td_cost = td.clone()
    td_cost["next", "cost"] = td["next", "reward"] * 2
    _assert_differ(_losses(loss, "bsac", td_cost), base)
    loss.set_keys(reward=None)
    assert loss.tensor_keys.reward == "reward" and ("next", "reward") in loss.in_keys
    _assert_same(_losses(loss, "bsac", td_cost), base)


# ------------------------------------------------------------------ NO_KEY switches off
@pytest.mark.parametrize("name", MAKERS)
def test_no_key_switches_the_mask_off(name):
    loss = _loss(name)
    td = _td()
    masked = _losses(loss, name, td)
    _no_warning(loss.set_keys, valid=NO_KEY)
    assert loss.tensor_keys.valid is NO_KEY and ("next", "applied_valid") not in loss.in_keys
    unmasked = _losses(loss, name, td.exclude(("next", "applied_valid")))  # the entry is not read
    _assert_differ(unmasked, masked)  # two rows were invalid
    all_valid = td.clone()
    all_valid["next", "applied_valid"][:] = True
    loss.set_keys(valid="applied_valid")  # back on
    assert ("next", "applied_valid") in loss.in_keys
    _assert_same(_losses(loss, name, td), masked)
    for k, v in _losses(loss, name, all_valid).items():
        torch.testing.assert_close(v, unmasked[k], msg=k)


@pytest.mark.parametrize("name", MAKERS)
def test_no_key_switches_the_applied_action_off(name):
    loss = _loss(name)
    td = _td()
    applied = _losses(loss, name, td)
    _no_warning(loss.set_keys, applied_action=NO_KEY)
    assert loss.tensor_keys.applied_action is NO_KEY
    assert "action" in loss.in_keys and ("next", "applied_action") not in loss.in_keys
    own = _losses(loss, name, td.exclude(("next", "applied_action")))
    _assert_differ(own, applied)
    swapped = td.clone()
    swapped["action"] = td["next", "applied_action"]
    _assert_same(_losses(loss, name, swapped), applied)  # the policy's action is now what acted


@pytest.mark.parametrize("name", MAKERS)
def test_no_key_is_refused_for_a_key_the_loss_always_reads(name):
    loss = _loss(name)
    with pytest.raises(ValueError, match=r"reward=NO_KEY: .* always reads reward; only \[.*'valid'.*\] can be"):
        loss.set_keys(reward=NO_KEY)
    assert loss.tensor_keys.reward == "reward"


@pytest.mark.parametrize("name", MAKERS)
def test_missing_mask_names_the_switch(name):
    loss = _loss(name)
    with pytest.raises(KeyError, match=r"reads valid=\('next', 'applied_valid'\).*set_keys\(valid=NO_KEY\)"):
        loss(_td().exclude(("next", "applied_valid")))


def test_no_key_survives_copy_deepcopy_and_pickle():
    assert copy.copy(NO_KEY) is NO_KEY and copy.deepcopy(NO_KEY) is NO_KEY
    assert pickle.loads(pickle.dumps(NO_KEY)) is NO_KEY
    assert repr(NO_KEY) == "NO_KEY" and type(NO_KEY)() is NO_KEY
    loss = _loss("bsac")
    loss.set_keys(valid=NO_KEY)
    clone = copy.deepcopy(loss)
    assert clone.tensor_keys.valid is NO_KEY and clone.in_keys == loss.in_keys


# ------------------------------------------------------------------ the deprecated None
@pytest.mark.parametrize("name", MAKERS)
@pytest.mark.parametrize("key", ["valid", "applied_action"])
def test_none_still_switches_off_with_a_deprecation_warning(name, key):
    loss, ref = _loss(name), _loss(name)
    with pytest.warns(DeprecationWarning, match=rf"set_keys\({key}=None\).*deprecated.*{key}=NO_KEY") as rec:
        loss.set_keys(**{key: None})
    assert rec[0].filename == __file__  # points at the caller
    ref.set_keys(**{key: NO_KEY})
    assert getattr(loss.tensor_keys, key) is NO_KEY and loss.in_keys == ref.in_keys
    td = _td()
    _assert_same(_losses(loss, name, td), _losses(ref, name, td))


# ------------------------------------------------------------------ the algorithms' keys
@pytest.mark.parametrize("algorithm", ["bsac", "sacas", "mapping", "sac"])
def test_bsac_keys_set_without_a_warning(algorithm):
    keys = bsac_keys(algorithm)
    assert all(v is not None for v in keys.values())
    loss = _loss("bsac")
    _no_warning(loss.set_keys, **keys)
    _no_warning(loss.set_keys, **{**keys, "discount": "discount"})  # the recipe's n-step keys
    off = algorithm in ("mapping", "sac")
    assert (loss.tensor_keys.valid is NO_KEY) == off and (loss.tensor_keys.applied_action is NO_KEY) == off


# ------------------------------------------------------------------ in_keys (what a replay buffer stores)
def test_default_in_keys_of_each_loss():
    nxt = lambda k: ("next", k)  # noqa: E731
    assert _loss("bsac").in_keys == [
        nxt("decision_augmented"), nxt("decision_next_augmented"), "belief", nxt("belief"), nxt("applied_action"),
        nxt("reward"), nxt("done"), nxt("terminated"), nxt("applied_valid")]
    assert _loss("adsac").in_keys == [
        nxt("decision_augmented"), "belief", nxt("belief"), nxt("applied_action"), nxt("reward"), nxt("terminated"),
        nxt("done"), nxt("applied_valid")]
    assert _loss("vdpo").in_keys == [
        nxt("decision_augmented"), "belief", nxt("belief"), nxt("applied_action"), nxt("reward"), nxt("terminated"),
        nxt("done"), nxt("applied_valid")]
    bsac = _loss("bsac")
    bsac.set_keys(discount="discount")
    assert bsac.in_keys[-1] == "discount"
    vdpo = _loss("vdpo")
    vdpo.set_keys(discount="discount")
    assert vdpo.in_keys.index("discount") == 6
