"""recipes/passive_policies.py: the return of the policies that read nothing (the floor a delayed
learner on a Gymnasium task is compared with)."""

import json

import pytest
from _recipes import load_recipe


def test_zero_policy_outlasts_random_and_reruns_the_same(tmp_path):
    rec = load_recipe("passive_policies")
    out = tmp_path / "passive.json"
    rows = rec.main(["--env", "InvertedPendulum-v5", "--episodes", "5", "--seed", "7", "--out", str(out)])
    zero, rand = rows
    assert (zero["policy"], rand["policy"]) == ("zero", "random")
    # a pendulum left alone falls slower than one pushed at random
    assert zero["length"]["mean"] > rand["length"]["mean"]
    # InvertedPendulum-v5 pays 1 per step the pole stays up, 0 on the step it falls
    assert zero["return"]["mean"] == pytest.approx(zero["length"]["mean"] - 1)
    again = rec.rollout("InvertedPendulum-v5", "random", episodes=5, seed=7)
    assert again == rand
    assert rec.rollout("InvertedPendulum-v5", "random", episodes=5, seed=8) != rand
    saved = json.loads(out.read_text())
    assert saved["rows"] == rows and saved["seed"] == 7
    assert not list(tmp_path.glob("*.tmp"))


def test_bad_arguments_name_the_allowed_values():
    rec = load_recipe("passive_policies")
    with pytest.raises(SystemExit, match="--policies='still'.*zero, random"):
        rec.main(["--policies", "still"])
    with pytest.raises(SystemExit, match="--episodes=0"):
        rec.main(["--episodes", "0"])
    with pytest.raises(ValueError, match="policy='still'"):
        rec.rollout("InvertedPendulum-v5", "still", episodes=1, seed=0)
