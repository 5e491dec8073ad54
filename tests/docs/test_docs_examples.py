"""The Python examples of the docs run and print what they say: every ```python block of
docs/own_loop.md and of README.md is executed, and a ``# <output>`` comment line right after
a print must match what it printed."""

import contextlib
import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = ["docs/own_loop.md", "docs/torchrl-upstream.md", "README.md"]


def _blocks(page):
    text = (ROOT / page).read_text()
    return [pytest.param(b, id=f"{page}:{text[: m.start()].count(chr(10)) + 1}")
            for m in re.finditer(r"```python\n(.*?)```", text, re.S) for b in [m.group(1)]]


BLOCKS = [b for page in PAGES for b in _blocks(page)]


def test_the_pages_have_examples():
    ids = [b.id for b in BLOCKS]
    assert sum(i.startswith("docs/own_loop.md") for i in ids) == 2 and sum(i.startswith("README.md") for i in ids) >= 3
    assert sum(i.startswith("docs/torchrl-upstream.md") for i in ids) == 1


def test_the_upstream_page_covers_the_differences_and_the_clash():
    """docs/torchrl-upstream.md: the RFC, each difference, both in one program, the contribution."""
    text = (ROOT / "docs" / "torchrl-upstream.md").read_text()
    assert "https://github.com/pytorch/rl/issues/4422" in text
    rows = [line.split(" | ")[0].strip("| ") for line in text.splitlines() if line.startswith("| ")]
    for row in ("the delay", "order of arrival", "the true state", "reset", "where the state lives"):
        assert row in rows, row
    for words in ("per episode", "newest-wins", '"belief"', "registered buffers", "in the tensordict"):
        assert words in text, words
    for heading in ("## Both in one program", "## What this library would contribute upstream"):
        assert heading in text
    import torchrl.envs.transforms as rl_transforms
    # The page's program runs whether or not torchrl ships its own ObservationDelay; while it
    # does not, the page must say so.
    if not hasattr(rl_transforms, "ObservationDelay"):
        assert "torchrl 0.15" in text

@pytest.mark.parametrize("code", BLOCKS)
def test_example_runs_and_prints_what_it_says(code, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "<docs>", "exec"), {"__name__": "__docs__"})
    # "print(...)\n# expected" pairs: the expected line is what the print wrote.
    expected = re.findall(r"^print\(.*\)\n# (.*)$", code, re.M)
    printed = [line for line in out.getvalue().splitlines() if line.strip()]
    for want in expected:
        assert want in printed, f"printed {printed}, the docs say {want!r}"
