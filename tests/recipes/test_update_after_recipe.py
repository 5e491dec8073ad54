"""optim.update_after: the frame count at which gradient updates start, apart from how long the
collector acts at random (collector.init_random_frames); null keeps the two together."""

import pytest
import torch
from _recipes import load_recipe, small_run


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_update_after")


def _updates(recipe, out, *overrides):
    # 300 frames in batches of 50 (2 robots), random actions for the first 200, UTD 1
    recipe.main([*small_run("collector.init_random_frames=200", *overrides), "collector.total_frames=300",
                 f"run.out_dir={out}"])
    return torch.load(out / "checkpoint.pt", weights_only=True)["updates"]


def test_updates_start_at_update_after_not_at_the_end_of_the_random_phase(tmp_path, recipe):
    # The check follows each batch: frames 200, 250, 300 update by default (3 x 50); from 50 on,
    # all six batches do; from 250, the last two.
    assert _updates(recipe, tmp_path / "default") == 150
    assert _updates(recipe, tmp_path / "early", "optim.update_after=50") == 300
    assert _updates(recipe, tmp_path / "late", "optim.update_after=250") == 100


def test_a_bad_update_after_is_refused(tmp_path, recipe):
    with pytest.raises(ValueError, match=r"optim.update_after must be null .* or an integer >= 0.*got -1"):
        recipe.main([*small_run("optim.update_after=-1"), f"run.out_dir={tmp_path / 'neg'}"])
    with pytest.raises(ValueError, match=r"performs no gradient update: updates start once optim.update_after \(1000\)"):
        recipe.main([*small_run("optim.update_after=1000"), "collector.total_frames=300", f"run.out_dir={tmp_path / 'late'}"])
