"""The documents a reader starts from: README.md and RESULTS.md stay short (issue 30: at most
2,000 and 3,000 words, as `wc -w` counts them), every relative link and every figure or
result file they and docs/ name exists, and every `python -m m2h_jax...` command they give
names a module that exists (the history's rounds keep the names of their day)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", ROOT / "RESULTS.md", *sorted((ROOT / "docs").rglob("*.md"))]


@pytest.mark.parametrize(("name", "limit"), [("README.md", 2000), ("RESULTS.md", 3000)])
def test_front_pages_within_their_word_limits(name, limit):
    words = len((ROOT / name).read_text().split())  # what `wc -w` counts
    assert words <= limit, f"{name}: {words} words, the limit is {limit}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_and_named_result_files_exist(doc):
    text = doc.read_text()
    missing = [t for t in re.findall(r"\]\(([^)#\s]+)\)", text)
               if not t.startswith(("http://", "https://")) and not (doc.parent / t).exists()]
    missing += [t for t in re.findall(r"`(docs/(?:results/)?[\w./-]+\.(?:png|json|md))`", text)
                if not (ROOT / t).exists()]  # fmt: skip
    assert not missing, f"{doc.name} names files that do not exist: {missing}"


@pytest.mark.parametrize("doc", [d for d in DOCS if d.name != "history.md"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_commands_named_exist(doc):
    mods = set(re.findall(r"python -m (m2h_jax(?:\.\w+)*)", doc.read_text()))
    missing = sorted(m for m in mods if importlib.util.find_spec(m) is None)
    assert not missing, f"{doc.name} gives commands of modules that do not exist: {missing}"


def test_history_keeps_every_round():
    """RESULTS.md's rounds moved to docs/results/history.md with their headings."""
    text = (ROOT / "docs" / "results" / "history.md").read_text()
    rounds = {int(n) for n in re.findall(r"^## Round (\d+)", text, re.M)}
    assert set(range(1, 12)) <= rounds
    assert "## Investigation after round 1" in text
