"""recipes/delay_transfer.py: policies evaluated across links, refused where their history
cannot cover a link, resumable."""

import json

import pytest
import torch

from _recipes import load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.envs import OBS_DIM, FreeFloatingEnv
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.policies import save_policy
from torchrl_teleop.modules import make_actor

dt = load_recipe("delay_transfer")
N_ACT = 3


def _policy(path, delay: DelayConfig):
    torch.manual_seed(0)
    k = delay.effective_history
    in_dim = OBS_DIM["free-floating"] + k * N_ACT + 1
    actor = make_actor("augmented", in_dim, FreeFloatingEnv().action_spec, hidden=(8, 8))
    save_policy(path, actor, algorithm="bsac", delay=delay, hidden=(8, 8), in_dim=in_dim)
    return str(path)


def test_links_parse_and_bad_ones_are_named():
    assert dt.parse_link("c-5") == DelayConfig(5)
    assert dt.parse_link("r-4") == DelayConfig(4, obs_jitter=2)
    with pytest.raises(ValueError, match="--links: 'd-4' is not a link; allowed forms: c-<d>"):
        dt.parse_link("d-4")
    with pytest.raises(ValueError, match="even d"):
        dt.parse_link("r-3")
    with pytest.raises(ValueError, match="LABEL=PATH"):
        dt.labelled_file("--policy", "nolabel.pt")


def test_matrix_covers_refuses_and_resumes(tmp_path, monkeypatch):
    k10 = _policy(tmp_path / "k10.pt", DelayConfig(4, obs_delay=2, obs_jitter=2, action_jitter=2, history=10,
                                                   age_scale="history"))
    c6 = _policy(tmp_path / "c6.pt", DelayConfig(6))
    out = tmp_path / "out"
    argv = ["--policy", f"K10={k10}", "--policy", f"c-6={c6}", "--links", "c-2,c-8,r-4", "--episodes", "2",
            "--out", str(out)]
    res = dt.main(argv)
    assert all(res["K10"][link]["covered"] for link in ("c-2", "c-8", "r-4"))
    assert res["K10"]["c-8"]["delay"]["history"] == 10 and res["K10"]["c-8"]["delay"]["age_scale"] == "history"
    assert res["c-6"]["c-2"]["covered"] and res["c-6"]["r-4"]["covered"]  # 4 + 2 <= 6
    assert not res["c-6"]["c-8"]["covered"] and "K=6" in res["c-6"]["c-8"]["reason"]
    md = (out / "transfer.md").read_text()
    assert "| c-6 | constant delay 6" in md and "n/c" in md
    assert (out / "transfer.png").read_bytes()[:4] == b"\x89PNG"
    stored = json.loads((out / "transfer.json").read_text())
    assert stored["results"] == json.loads(json.dumps(res))

    # a rerun evaluates nothing it has; a new link is added
    calls = []
    real = dt.evaluate
    monkeypatch.setattr(dt, "evaluate", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    dt.main(argv)
    assert calls == []
    dt.main(argv[:5] + ["c-2,c-8,r-4,c-4"] + argv[6:])
    assert len(calls) == 2  # c-4 for each policy
    with pytest.raises(ValueError, match=f"episodes=2, seed={HELD_OUT_SEED}"):
        dt.main(argv[:7] + ["3"] + argv[8:])
