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


@pytest.mark.parametrize("override, algorithm", [("optim.n_step=3", "adsac"), ("optim.n_step=2", "vdpo"),
                                                 ("optim.n_step=0", "bsac")])
def test_n_step_refused_where_it_does_not_apply(tmp_path, recipe, override, algorithm):
    with pytest.raises(ValueError, match=override.split("=")[0]):
        recipe.main([*SMALL, override, f"algorithm={algorithm}", f"run.out_dir={tmp_path / 'x'}"])


def test_the_defaults_are_the_papers_one_step_learner():
    from train_config import compose_config

    cfg = compose_config([])
    assert (cfg.optim.n_step, cfg.network.layer_norm, cfg.optim.lr, cfg.optim.target_entropy) == (1, False, 3e-4, None)
