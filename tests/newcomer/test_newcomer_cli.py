"""One CLI style: the training recipe is a Hydra app (its config is a tree of ~50 typed
keys, overridden as key=value and swept with -m); every other script under recipes/ is an
argparse script whose every flag has help text, and the scripts agree on flag names."""

import argparse
from pathlib import Path

import pytest
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
HYDRA_APPS = {"bsac_freefloating"}
OTHERS = {"teleop_live", "evaluate_long_delay"}  # not covered here: the live link's and the long-delay study's scripts
#: Every script under recipes/ and recipes/paper/ (``paper/<name>``) but the ones above.
SCRIPTS = sorted(p.relative_to(ROOT / "recipes").with_suffix("").as_posix()
                 for p in [*(ROOT / "recipes").glob("*.py"), *(ROOT / "recipes" / "paper").glob("*.py")]
                 if p.stem not in HYDRA_APPS | OTHERS)


class _Stop(Exception):
    pass


def parser_of(name, monkeypatch) -> argparse.ArgumentParser:
    """The script's own parser, caught when its main() parses (nothing runs)."""
    mod = load_recipe(name, alias=f"_cli_{name.replace('/', '_')}")
    caught = []

    def parse(self, argv=None, namespace=None):
        caught.append(self)
        raise _Stop

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", lambda self, *a, **k: parse(self))
    with pytest.raises(_Stop):
        mod.main([])
    return caught[0]


def _actions(parser, prefix=""):
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _actions(sub, f"{prefix}{name} ")
            continue
        yield prefix + ("/".join(a.option_strings) or a.dest), a


def test_every_script_is_listed():
    assert {"evaluate", "render_rollout", "sb3_sac_delayed", "plot_run", "delay_transfer", "paper/plot_grid",
            "paper/grid_status"} <= set(SCRIPTS)
    for name in SCRIPTS:  # a script: it runs as python recipes/<name>.py
        assert '__name__ == "__main__"' in (ROOT / "recipes" / f"{name}.py").read_text(), name


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_flag_has_help(name, monkeypatch):
    parser = parser_of(name, monkeypatch)
    assert parser.description, name
    missing = [flag for flag, a in _actions(parser) if not (a.help and a.help.strip()) and a.help != argparse.SUPPRESS]
    assert missing == [], f"{name}: flags without help text: {missing}"


def test_evaluate_and_render_rollout_agree_on_name(monkeypatch):
    import torch

    from torchrl_teleop.policies import pretrained
    from torchrl_teleop.policies import load_policy

    for name in ("evaluate", "render_rollout"):
        flags = {f for f, _ in _actions(parser_of(name, monkeypatch))}
        assert any("--name" in f.split("/") for f in flags), name
    monkeypatch.undo()
    # ... and the same name means the same shipped file in both
    evaluate, render = load_recipe("evaluate", alias="_cli_eval_name"), load_recipe("render_rollout", alias="_cli_render_name")
    for shipped in pretrained.list_policies():
        path = Path(evaluate.resolve_policy(None, shipped))
        assert path == pretrained.results_dir() / f"{shipped}_policy.pt" and path.is_file()
        env, actor, caption, _ = render.build(render.parse_args(["--name", shipped, "--out", "x.gif"]))
        env.close()
        ref, meta = load_policy(path)
        assert caption.startswith(meta["algorithm"]), (shipped, caption)
        assert all(torch.equal(a, b) for a, b in zip(actor.state_dict().values(), ref.state_dict().values())), shipped
