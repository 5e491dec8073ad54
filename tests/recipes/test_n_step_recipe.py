"""optim.n_step and network.layer_norm in the recipe: the buffer holds n-step rows (with
their discount) that survive a resume; the options are refused where they do not apply."""

import pytest
import torch
from _recipes import SMALL_RUN, load_recipe

SMALL = SMALL_RUN


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_nstep")


def test_n_step_rows_in_the_buffer_and_resume(tmp_path, recipe):
    out = tmp_path / "run"
    gamma = 0.9
    opts = [*SMALL, "optim.n_step=3", f"optim.gamma={gamma}", "network.layer_norm=true"]
    recipe.main([*opts, "collector.total_frames=200", f"run.out_dir={out}"])
    recipe.main([*opts, "collector.total_frames=300", f"run.resume={out}"])
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 300
    buf = ckpt["buffer"]
    disc = buf["discount"].flatten()
    assert disc.shape[0] == 300
    levels = torch.tensor([gamma, gamma**2, gamma**3])
    assert torch.isclose(disc[:, None], levels[None]).any(1).all()
    # most rows look 3 steps ahead; rows at an episode's or a batch's end fewer
    assert (torch.isclose(disc, levels[2])).float().mean() > 0.8
    assert (~torch.isclose(disc, levels[2])).any()
    # the rewards are n-step sums: they differ from the one-step rewards of the same frames
    plain = tmp_path / "plain"
    recipe.main([*SMALL, f"optim.gamma={gamma}", "optim.n_step=1", "collector.total_frames=200", f"run.out_dir={plain}"])
    one = torch.load(plain / "checkpoint.pt", weights_only=True)["buffer"]
    assert "discount" not in one
    n = one["next"]["reward"].shape[0]
    assert not torch.allclose(buf["next"]["reward"][:n], one["next"]["reward"])


@pytest.mark.parametrize("override, algorithm", [("optim.n_step=3", "adsac"), ("optim.n_step=0", "vdpo"),
                                                 ("optim.n_step=0", "bsac")])
def test_n_step_refused_where_it_does_not_apply(tmp_path, recipe, override, algorithm):
    with pytest.raises(ValueError, match=override.split("=")[0]):
        recipe.main([*SMALL, override, f"algorithm={algorithm}", f"run.out_dir={tmp_path / 'x'}"])


def test_vdpo_n_step_rows_shift_only_the_reference_target(tmp_path, recipe):
    """VDPO with optim.n_step=3: the stored rows hold the 3-step reward and the true state 3 steps
    ahead, while the delayed actor's input, the applied command and the belief stay the row's own
    (BC and the belief regression pair x_j with s_t); the run resumes."""
    gamma = 0.9
    opts = [*SMALL, "algorithm=vdpo", f"optim.gamma={gamma}"]
    out, plain = tmp_path / "n3", tmp_path / "n1"
    recipe.main([*opts, "optim.n_step=3", "collector.total_frames=200", f"run.out_dir={out}"])
    recipe.main([*opts, "optim.n_step=3", "collector.total_frames=300", f"run.resume={out}"])
    recipe.main([*opts, "collector.total_frames=100", f"run.out_dir={plain}"])
    buf = torch.load(out / "checkpoint.pt", weights_only=True)["buffer"]
    one = torch.load(plain / "checkpoint.pt", weights_only=True)["buffer"]
    assert "discount" not in one and buf["discount"].shape[0] == 300
    disc = buf["discount"].flatten()
    assert (torch.isclose(disc, torch.tensor(gamma**3))).float().mean() > 0.8
    # The first 100 frames act at random in both runs (the same seed): the same steps. Each batch
    # of 50 is 2 envs x 25 steps, stored env by env, so row i + k is the same env's step t + k.
    n = 100
    for key in ("decision_augmented", "applied_action", "applied_valid"):
        assert torch.equal(buf["next"][key][:n], one["next"][key][:n]), key
    assert torch.equal(buf["belief"][:n], one["belief"][:n])
    whole = [i for i in range(n) if i % 25 <= 22 and torch.isclose(disc[i], torch.tensor(gamma**3))]
    assert len(whole) > 40
    r = one["next"]["reward"].flatten()
    for i in whole:
        assert torch.equal(buf["next"]["belief"][i], one["next"]["belief"][i + 2])
        torch.testing.assert_close(buf["next"]["reward"][i, 0], r[i] + gamma * r[i + 1] + gamma**2 * r[i + 2])
    assert not torch.equal(buf["next"]["belief"][:n], one["next"]["belief"][:n])


def test_the_defaults_are_the_papers_one_step_learner():
    from torchrl_teleop.trainers.config import compose_config

    cfg = compose_config([])
    assert (cfg.optim.n_step, cfg.network.layer_norm, cfg.optim.lr, cfg.optim.target_entropy) == (1, False, 3e-4, None)
