"""The trainer's pieces as units: the update schedule, the actor warm-up, the Polyak actor,
the checkpoint round trip, the stages, and validation before anything is written. Each test
builds an OffPolicyTrainer (env, networks, loss, buffer, logs) and drives its update step by
hand, without the collector or an evaluation."""

import pytest
import torch
from _recipes import SMALL_RUN

from torchrl_teleop.trainers import OffPolicyTrainer, UpdateSchedule, compose_config, prepare, validate
from torchrl_teleop.trainers.hooks import ActorWarmup, Hook, PolyakActor

BSAC_D6 = __import__("pathlib").Path(__file__).resolve().parents[2] / "results" / "bsac_d6_policy.pt"


def _cfg(tmp_path, *overrides):
    return validate(compose_config([*SMALL_RUN, "collector.total_frames=300", f"run.out_dir={tmp_path}", *overrides]))


def _trainer(tmp_path, *overrides, resume=False):
    cfg = _cfg(tmp_path, *overrides)
    return OffPolicyTrainer(cfg, cfg.run.out_dir, resume=resume)


def _fill(trainer, steps=50):
    """A random-action rollout of the trainer's env into its buffer (as a collector batch)."""
    batch = trainer.env.rollout(steps, break_when_any_done=False)
    trainer._store(batch)
    trainer.frames += batch.numel()
    return batch


def _actor_state(trainer):
    return {k: v.clone() for k, v in trainer.nets.actor.state_dict().items()}


def _log_alpha(trainer):
    return float([v for k, v in trainer.loss.state_dict().items() if k.endswith("log_alpha")][0])


# ---------------------------------------------------------------------------- update schedule
@pytest.mark.parametrize("update_after, expected", [(None, 150), (50, 300), (250, 100)])
def test_updates_start_at_update_after_not_at_the_end_of_the_random_phase(update_after, expected):
    # 300 frames in batches of 50, random actions for the first 200, UTD 1: the check follows
    # each batch, so frames 200, 250, 300 update by default (3 x 50); from 50 on all six
    # batches do; from 250 the last two.
    schedule = UpdateSchedule(update_after=200 if update_after is None else update_after, batch_size=32, utd=1.0)
    total = 0
    for frames in range(50, 301, 50):
        total += schedule.num_updates(frames, buffer_rows=frames, batch_frames=50)
    assert total == expected


def test_no_update_before_the_buffer_holds_a_batch_and_utd_rounds():
    s = UpdateSchedule(update_after=0, batch_size=64, utd=0.25)
    assert s.num_updates(50, buffer_rows=50, batch_frames=50) == 0
    assert s.num_updates(100, buffer_rows=100, batch_frames=50) == 12  # round(12.5) to even
    assert UpdateSchedule(0, 1, 0.001).num_updates(10, 10, 10) == 1  # at least one


@pytest.mark.parametrize("override, first", [("optim.update_after=50", 50), ("collector.init_random_frames=200", 200)])
def test_the_trainer_schedules_from_its_config(tmp_path, override, first):
    t = _trainer(tmp_path, override)
    assert (t.schedule.update_after, t.schedule.batch_size, t.schedule.utd) == (first, 32, 1.0)


# ---------------------------------------------------------------------------- actor warm-up and rates
def test_actor_warmup_trains_the_critic_only_then_everything(tmp_path):
    """optim.actor_warmup=N: the first N updates leave the actor and alpha exactly as they were."""
    t = _trainer(tmp_path, f"run.init_policy={BSAC_D6}", "optim.actor_warmup=5", "network.hidden=256")
    assert isinstance(t.hooks[0], ActorWarmup)
    _fill(t)
    start = _actor_state(t)
    critic = {k: v.clone() for k, v in t.nets.critic.state_dict().items()}
    assert t._optimize(5) == 5
    for k, v in t.nets.actor.state_dict().items():
        torch.testing.assert_close(v, start[k], atol=0, rtol=0, msg=k)
    assert _log_alpha(t) == 0.0  # alpha_init 1.0, untouched
    assert any(not torch.equal(v, critic[k]) for k, v in t.nets.critic.state_dict().items())
    t._optimize(3)  # updates 5..7: everything trains
    assert any(not torch.equal(v, start[k]) for k, v in t.nets.actor.state_dict().items())
    assert _log_alpha(t) != 0.0
    assert {g["name"]: g["lr"] for g in t.updater.optimizer.param_groups} == {"actor": 3e-4, "critic": 3e-4, "alpha": 3e-4}


def test_the_warmup_hook_freezes_at_its_first_update_and_thaws_at_its_last():
    class Group(dict):
        pass

    class Opt:
        param_groups = [Group(name="actor", lr=1.0), Group(name="critic", lr=2.0), Group(name="alpha", lr=3.0)]

    class T:
        updater = type("U", (), {"optimizer": Opt()})()
        ops = []

        def register_op(self, stage, op):
            self.ops.append((stage, op))

    h, t = ActorWarmup(updates=2, actor_lr=0.5, lr=2.0), T()
    h.register(t)
    assert [s for s, _ in t.ops] == ["pre_step"]
    lrs = []
    for update in range(4):
        h.pre_step(t, update)
        lrs.append(tuple(g["lr"] for g in Opt.param_groups))
    assert lrs == [(0.0, 2.0, 0.0), (0.0, 2.0, 0.0), (0.5, 2.0, 2.0), (0.5, 2.0, 2.0)]


def test_actor_lr_sets_the_actors_rate_only(tmp_path):
    t = _trainer(tmp_path, f"run.init_policy={BSAC_D6}", "optim.actor_lr=1e-12", "network.hidden=256")
    _fill(t)
    start = _actor_state(t)
    t._optimize(10)
    for k, v in t.nets.actor.state_dict().items():
        torch.testing.assert_close(v, start[k], atol=1e-6, rtol=0, msg=k)
    assert _log_alpha(t) != 0.0  # alpha at optim.lr
    assert {g["name"]: g["lr"] for g in t.updater.optimizer.param_groups} == {"actor": 1e-12, "critic": 3e-4, "alpha": 3e-4}


# ---------------------------------------------------------------------------- Polyak actor
def test_the_shipped_policy_is_the_polyak_average_and_survives_a_resume(tmp_path):
    rho = 0.5
    t = _trainer(tmp_path, f"optim.actor_polyak={rho}")
    assert isinstance(t.policy, torch.nn.Module) and t.policy is not t.nets.actor
    _fill(t)
    avg = {k: v.clone() for k, v in t.policy.state_dict().items()}
    t._optimize(1)
    online = t.nets.actor.state_dict()
    weights = [k for k in avg if k.endswith("weight")]
    assert weights
    for k in weights:  # avg = rho avg + (1 - rho) actor, after the update
        torch.testing.assert_close(t.policy.state_dict()[k], rho * avg[k] + (1 - rho) * online[k])
        assert not torch.equal(t.policy.state_dict()[k], online[k])
    t._optimize(4)
    t._t_start = __import__("time").time()
    t.checkpoint()
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert set(ckpt["actor_polyak"]) == set(t.policy.state_dict())
    # the file written is the average, not the learning actor
    t.frames = 50
    t.save_policy(tmp_path / "p.pt")
    from torchrl_teleop.policies import load_policy

    shipped, meta = load_policy(tmp_path / "p.pt")
    assert all(torch.equal(shipped.state_dict()[k], t.policy.state_dict()[k]) for k in weights)
    # the trainer's evaluations are those of the shipped average
    from torchrl_teleop.env_factory import DelayConfig
    from torchrl_teleop.evaluation import evaluate

    ours = t.evaluate(2, seed=5)
    ref = evaluate(shipped, DelayConfig(delay=6), "bsac", episodes=2, seed=5, meta=meta, env_kwargs=meta["env_kwargs"])
    assert (ref["success_rate"], ref["steps_mean"], ref["return_mean"]) == \
        (ours["success_rate"], ours["steps_mean"], ours["return_mean"])
    # a resume continues the stored average, it does not restart it from the actor
    r = _trainer(tmp_path, f"optim.actor_polyak={rho}", resume=True)
    assert all(torch.equal(r.policy.state_dict()[k], t.policy.state_dict()[k]) for k in weights)
    assert not all(torch.equal(r.policy.state_dict()[k], r.nets.actor.state_dict()[k]) for k in weights)


def test_polyak_off_ships_the_actor_and_a_checkpoint_without_the_average_is_refused(tmp_path):
    t = _trainer(tmp_path)
    assert t.policy is t.nets.actor and not any(isinstance(h, PolyakActor) for h in t.hooks)
    _fill(t)
    t._optimize(2)
    t._t_start = __import__("time").time()
    t.checkpoint()
    assert "actor_polyak" not in torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    with pytest.raises(ValueError, match="optim.actor_polyak=0.9 but the checkpoint holds no averaged actor"):
        _trainer(tmp_path, "optim.actor_polyak=0.9", resume=True)
    for bad in ("1.0", "-0.1", "nan"):
        with pytest.raises(ValueError, match="optim.actor_polyak must be in"):
            _cfg(tmp_path, f"optim.actor_polyak={bad}")


# ---------------------------------------------------------------------------- checkpoint round trip
def test_a_resumed_trainer_has_the_buffer_counters_phase_and_random_stream_of_its_checkpoint(tmp_path):
    t = _trainer(tmp_path, "optim.actor_every=3")
    _fill(t)
    t._optimize(4)
    t._t_start = __import__("time").time()
    rng = torch.get_rng_state()
    t.checkpoint()
    assert torch.equal(torch.load(tmp_path / "checkpoint.pt", weights_only=True)["torch_rng"], rng)
    rows = t.rb.storage[: len(t.rb)].clone()
    r = _trainer(tmp_path, "optim.actor_every=3", resume=True)
    assert (r.frames, r.updates, r.updater.step_count, len(r.rb)) == (t.frames, 4, 4, len(t.rb))
    got = r.rb.storage[: len(r.rb)]
    for key in rows.keys(True, True):
        assert torch.equal(got[key], rows[key]), key
    for (k, a), b in zip(t.loss.state_dict().items(), r.loss.state_dict().values()):
        assert torch.equal(a, b), k


def test_step_count_refuses_what_is_not_a_count(tmp_path):
    t = _trainer(tmp_path)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="step_count must be an integer >= 0"):
            t.updater.step_count = bad


# ---------------------------------------------------------------------------- stages
def test_hooks_run_at_their_stages_in_order(tmp_path):
    calls = []

    class Counter(Hook):
        def register(self, trainer):
            trainer.register_op("pre_step", lambda tr, i: calls.append(("pre", i)))
            trainer.register_op("post_step", lambda tr: calls.append(("post", tr.updates)))

    cfg = _cfg(tmp_path)
    t = OffPolicyTrainer(cfg, cfg.run.out_dir, hooks=[Counter()])
    _fill(t)
    t._optimize(2)
    assert calls == [("pre", 0), ("post", 0), ("pre", 1), ("post", 0)]
    with pytest.raises(ValueError, match=r"stage='after_update' is not a trainer stage; allowed values: \['setup'"):
        t.register_op("after_update", print)


# ---------------------------------------------------------------------------- validation first
@pytest.mark.parametrize("override, match", [
    ("optim.update_after=-1", r"optim.update_after must be null .* or an integer >= 0.*got -1"),
    ("optim.update_after=1000", r"performs no gradient update: updates start once optim.update_after \(1000\)"),
    ("optim.actor_warmup=-1", "optim.actor_warmup must be an integer >= 0"),
    ("optim.actor_lr=0", "optim.actor_lr must be null or a finite number > 0"),
    ("eval.final_seed=-5", r"eval.final_seed=-5 must be an integer in \[0, 4294967295\]"),
    ("seed=-1", r"seed=-1 must be an integer in \[0, 4294967295\]"),
    (f"seed={2**32}", r"seed=4294967296 must be an integer"),
    ("delay.total=100000", r"delay.total=100000 .* needs about .* GiB, more than the"),
])
def test_bad_seeds_and_a_link_too_large_for_memory_are_refused_before_anything_is_written(tmp_path, override, match):
    out = tmp_path / "run"
    cfg = compose_config([*SMALL_RUN, "collector.total_frames=300", f"run.out_dir={out}", override])
    with pytest.raises(ValueError, match=match):
        prepare(cfg)
    assert not out.exists()
