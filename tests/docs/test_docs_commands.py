"""Every command the docs give runs as written: each ``python recipes/bsac_freefloating.py``
line composes through Hydra's ``--cfg job`` (the recipe's own entry point, in process), each
line of another recipe script parses with that script's own argparse parser, and every model
card's training command is the one generated from its run's stored config."""

import argparse
import ast
import contextlib
import io
import re
import shlex
import sys
from pathlib import Path

import pytest
import yaml
from torchrl_teleop.trainers.config import flat_config
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted({ROOT / "README.md", ROOT / "CONTRIBUTING.md", *ROOT.glob("docs/*.md"), *ROOT.glob("results/*.md"),
               *ROOT.glob("results/*/README.md"),
               *ROOT.glob("results/model_cards/*.md"), *ROOT.glob("recipes/grid/*.yaml"), *ROOT.glob("recipes/preset/*.yaml"),
               *ROOT.glob("recipes/*.py"), *ROOT.glob("recipes/paper/*.py")})
# (results/<folder>/*.md other than README.md are tables a script wrote, with the command that wrote them.)
# Placeholders the docs use for "your file here", and what stands in for them.
PLACEHOLDERS = {"POLICY": "results/bsac_d6_policy.pt", "P": "results/bsac_d6_policy.pt", "LAYOUT": "side", "S": "0",
                "D": "runs/x", "RUN": "runs/x", "OUT": "out.json", "LABEL": "label"}
SUBSTRINGS = {"$K": "0", "<a>": "bsac", "<name>": "bsac"}


def _snippets(path: Path) -> list[str]:
    """The text of ``path`` where commands live: code blocks and code spans of markdown,
    comments of YAML, the module docstring of a script."""
    text = path.read_text()
    if path.suffix == ".py":
        return [(ast.get_docstring(ast.parse(text)) or "").replace("\\\n", " ")]
    if path.suffix == ".yaml":
        return [line.lstrip("# ") for line in text.splitlines() if line.lstrip().startswith("#")]
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, re.S)
    rest = re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.S)
    spans = re.findall(r"`([^`\n]*python recipes/[^`\n]*)`", rest)
    return [b.replace("\\\n", " ") for b in blocks] + spans


def _split(line: str) -> list[str]:
    """The words of one command: quotes honoured, cut at a comment or a shell operator."""
    lex = shlex.shlex(line, posix=True, punctuation_chars=True)
    lex.whitespace_split, lex.commenters = True, "#"
    words = []
    try:
        for w in lex:
            if set(w) <= set("();<>|&"):
                break
            words.append(w)
    except ValueError:  # an unclosed quote: prose, not a command
        return []
    return words


def _commands():
    out = []
    for path in DOCS:
        for snippet in _snippets(path):
            for line in snippet.splitlines():
                for m in re.finditer(r"python (recipes/(?:paper/)?[a-z_0-9]+\.py)", line):
                    script = m.group(1)
                    if not (ROOT / script).exists() or script.endswith("teleop_live.py"):
                        continue
                    rest = line[m.end():]
                    for k, v in SUBSTRINGS.items():
                        rest = rest.replace(k, v)
                    args = [a for a in _split(rest) if a != "..."]
                    args = [PLACEHOLDERS.get(a, a) for a in args]
                    args = [f"{a.split('=', 1)[0]}={PLACEHOLDERS[a.split('=', 1)[1]]}" if "=" in a and
                            a.split("=", 1)[1] in PLACEHOLDERS else a for a in args]
                    out.append(pytest.param(script, args, id=f"{path.relative_to(ROOT)}:{script[8:-3]}:{' '.join(args)[:60]}"))
    return out


COMMANDS = _commands()
HYDRA = [c for c in COMMANDS if c.values[0] == "recipes/bsac_freefloating.py"]
ARGPARSE = [c for c in COMMANDS if c.values[0] != "recipes/bsac_freefloating.py"]


def test_the_docs_give_commands():
    assert len(HYDRA) >= 20 and len(ARGPARSE) >= 30
    files = {c.id.split(":")[0] for c in HYDRA}
    assert {"README.md", "results/README.md", "results/model_cards/bsac_d6.md"} <= files


def test_every_script_the_docs_name_exists():
    """A script moved (``recipes/paper/``) or gone leaves no stale path behind: every
    ``recipes/...py`` a doc, a results page or a script's text names is a file."""
    texts = {*DOCS, *ROOT.glob("results/**/*.md"), *ROOT.glob("benchmarks/*.py"), ROOT / "Makefile", ROOT / ".gitignore"}
    named = {(path.relative_to(ROOT).as_posix(), m) for path in texts
             for m in re.findall(r"(?<![\w/])(recipes/(?:[a-z_0-9]+/)*[a-z_0-9]+\.py)", path.read_text())}
    assert len(named) >= 20
    missing = sorted(f"{path}: {script}" for path, script in named if not (ROOT / script).is_file())
    assert missing == []


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating")


def cfg_job(recipe, args, monkeypatch):
    """``python recipes/bsac_freefloating.py ARGS --cfg job`` in process: (exit code, stdout, stderr)."""
    monkeypatch.setenv("HYDRA_MAIN_MODULE", "__main__")  # Hydra finds config.yaml beside the script
    monkeypatch.setattr(sys, "argv", ["bsac_freefloating.py", *[a for a in args if a != "-m"], "--cfg", "job"])
    out, err, code = io.StringIO(), io.StringIO(), 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            recipe.cli()
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def _sweep_jobs(args: list[str]) -> list[list[str]]:
    """The jobs of a ``-m`` line, one per value of each swept ``key=a,b,c`` (the other swept keys
    at their first value): ``--cfg job`` composes one job, not a sweep. Without ``-m`` the line
    is its one job."""
    if "-m" not in args:
        return [args]
    pairs = {i: a.split("=", 1) for i, a in enumerate(args) if "=" in a}
    swept = {i: (k, v.split(",")) for i, (k, v) in pairs.items() if "," in v and not set(v) & set("[](){}'\"")}
    first = [f"{swept[i][0]}={swept[i][1][0]}" if i in swept else a for i, a in enumerate(args)]
    return [first] + [[*first[:i], f"{k}={v}", *first[i + 1:]] for i, (k, values) in swept.items() for v in values[1:]]


def test_sweep_jobs_split_swept_keys_only():
    assert _sweep_jobs(["seed=0,1"]) == [["seed=0,1"]]
    assert _sweep_jobs(["-m", "seed=0,1", "delay=c-16,c-32", "x=[1,2]"]) == [
        ["-m", "seed=0", "delay=c-16", "x=[1,2]"], ["-m", "seed=1", "delay=c-16", "x=[1,2]"],
        ["-m", "seed=0", "delay=c-32", "x=[1,2]"]]


@pytest.mark.parametrize("script, args", HYDRA)
def test_recipe_lines_compose(script, args, recipe, monkeypatch):
    if args[-2:] == ["--cfg", "job"]:
        args = args[:-2]
    from torchrl_teleop.env_factory import ALGORITHMS

    for job in _sweep_jobs(args):
        code, out, err = cfg_job(recipe, job, monkeypatch)
        assert code == 0, f"{' '.join(job)}: {err}"
        assert yaml.safe_load(out)["algorithm"] in ALGORITHMS


class _Parsed(Exception):
    pass


@pytest.mark.parametrize("script, args", ARGPARSE)
def test_script_lines_parse(script, args, monkeypatch):
    """The script's own parser accepts the line (nothing runs: parsing stops it)."""
    name = script[len("recipes/"):-len(".py")]  # paper/<name> for a script of recipes/paper/
    mod = load_recipe(name, alias=f"_docs_{name.replace('/', '_')}")
    original = argparse.ArgumentParser.parse_args

    def parse(self, argv=None, namespace=None):
        ns = original(self, argv, namespace)
        raise _Parsed(ns)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(_Parsed):
        try:
            mod.main(args)
        except SystemExit as e:
            pytest.fail(f"{script} {' '.join(args)}: {err.getvalue()} (exit {e.code})")


# ---------------------------------------------------------------- model cards
@pytest.fixture(scope="module")
def cards():
    return load_recipe("model_cards")


def test_model_card_commands_are_generated_from_the_stored_configs(cards):
    assert cards.main(["--check"]) == 0
    for name in cards.RUNS:
        text = (cards.CARDS / f"{name}.md").read_text()
        assert cards.card_command(text) == cards.command(name)
        assert "--total-frames" not in text and "--algorithm" not in text  # no argparse spelling left


@pytest.mark.parametrize("name", ["bsac_d6", "sacas_d6", "mapping_d6", "sac_d6", "bsac_d6_obstacles",
                                  "bsac_d6_obstacle_avoidance"])
def test_a_model_card_command_gives_the_stored_config(name, cards, recipe, monkeypatch):
    """Through --cfg job, the card's command gives the run's stored value for every key
    the run stored (apart from how it was carried out: run.resume, run.if_exists, run.root)."""
    cmd = cards.card_command((cards.CARDS / f"{name}.md").read_text())
    code, out, err = cfg_job(recipe, shlex.split(cmd)[2:], monkeypatch)
    assert code == 0, err
    got = flat_config(yaml.safe_load(out))
    stored = cards.stored_config(cards.RUNS[name])
    differ = {k: (stored[k], got.get(k)) for k in stored if k not in cards._HOW and got.get(k) != stored[k]}
    assert differ == {}


def test_the_generator_reads_a_legacy_config_key_by_key(cards, tmp_path, monkeypatch):
    run = tmp_path / "legacy"
    run.mkdir()
    (run / "config.json").write_text('{"algorithm": "sacas", "seed": 2, "delay": 4, "obs_jitter": 2, "obs_delay": null,'
                                     ' "total_frames": 9000, "lr": 0.002, "obstacles": 0, "out_dir": "runs/a"}')
    monkeypatch.setattr(cards, "ROOT", tmp_path)
    # the keys the argparse recipe lacked mean the schema's defaults (the paper's one-step learner)
    assert cards.stored_config("legacy")["optim.n_step"] == 1
    assert cards.overrides(cards.stored_config("legacy")) == [
        "algorithm=sacas", "seed=2", "delay=r-4", "collector.total_frames=9000", "optim.lr=0.002", "run.out_dir=runs/a"]
    (run / "config.json").write_text('{"algorithm": "bsac", "seed": 0, "frobnicate": 1}')
    with pytest.raises(ValueError, match="frobnicate"):
        cards.stored_config("legacy")
