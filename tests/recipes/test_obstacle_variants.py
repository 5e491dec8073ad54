"""recipes/obstacle_variants.py: every policy on every layout and seed, contacts counted
without ending the episode, resumable."""

import json

import pytest
import torch

from _recipes import load_recipe
from torchrl_teleop.envs import OBS_DIM, FreeFloatingEnv
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.policies import save_policy
from torchrl_teleop.modules import make_actor

ov = load_recipe("obstacle_variants")


def _policy(path, env_kwargs):
    torch.manual_seed(0)
    in_dim = OBS_DIM["free-floating"] + 6 * 3 + 1
    actor = make_actor("augmented", in_dim, FreeFloatingEnv().action_spec, hidden=(8, 8))
    save_policy(path, actor, algorithm="bsac", delay=DelayConfig(6), hidden=(8, 8), in_dim=in_dim,
                extra={"frames": 70000, "env_kwargs": env_kwargs})
    return str(path)


def test_rows_resume_and_bad_input(tmp_path, monkeypatch):
    a = _policy(tmp_path / "a.pt", {"obstacles": "side", "C_obs": -1.0, "terminate_on_collision": True})
    b = _policy(tmp_path / "b.pt", {})
    out = tmp_path / "out"
    argv = ["--variant", f"ends at contact={a}", "--variant", f"free={b}", "--layouts", "side", "--seeds", "0,1",
            "--episodes", "3", "--out", str(out)]
    seen = []
    real = ov.evaluate
    monkeypatch.setattr(ov, "evaluate", lambda *x, **k: seen.append(k["env_kwargs"]) or real(*x, **k))
    rows = ov.main(argv)
    assert [(r["label"], r["seed"]) for r in rows] == [("ends at contact", 0), ("free", 0), ("ends at contact", 1), ("free", 1)]
    assert all("terminate_on_collision" not in kw and kw["obstacles"] == "side" for kw in seen)
    assert all(0 <= r["collision_rate"] <= 1 and r["episodes"] == 3 for r in rows)
    assert rows[0]["training"] == "70000 frames, side, C_obs=-1.0, ends at contact"
    assert rows[1]["training"] == "70000 frames, no obstacles"
    md = (out / "variants.md").read_text()
    assert md.count("| side |") == 4 and (out / "variants.png").read_bytes()[:4] == b"\x89PNG"
    assert len(json.loads((out / "variants.json").read_text())["rows"]) == 4
    seen.clear()
    ov.main(argv)
    assert seen == []  # nothing evaluated twice
    with pytest.raises(ValueError, match="--layouts: 'ring' is not a layout; allowed values"):
        ov.main(argv[:4] + ["--layouts", "ring", "--out", str(out)])
    with pytest.raises(ValueError, match="3 episodes"):
        ov.main(argv[:-4] + ["--episodes", "5", "--out", str(out)])
