"""The documents are documents: a README for users, citations that resolve, commands that exist,
numbers that come from committed results, and no machine paths or run history."""

import json
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md", ROOT / "flexmb" / "perf" / "README.md"]


def test_readme_is_short():
    assert (ROOT / "README.md").stat().st_size <= 10_000


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_history_or_machine_paths(path):
    text = path.read_text()
    assert not re.search(r"previous (session|run)|this session|last session|not committed", text, re.I)
    assert not re.search(r"(^|[\s`\"'(])/(tmp|work|root|home)/", text)


def test_formulation_sections_cited_in_docstrings_exist():
    sections = set(re.findall(r"^## (\d+)\.", (ROOT / "docs" / "formulation.md").read_text(), re.M))
    cited = set()
    for p in (ROOT / "flexmb").rglob("*.py"):
        cited |= set(re.findall(r"docs/formulation\.md §(\d+)", p.read_text()))
    assert cited and cited <= sections, cited - sections


def test_experiment_commands_in_the_docs_exist_with_results():
    """Every ``python experiments/<name>.py`` the docs quote is a committed script whose
    ``experiments/results/<name>.json`` and ``.png`` are committed too."""
    names = set()
    for p in DOCS:
        names |= set(re.findall(r"python experiments/(\w+)\.py", p.read_text()))
    assert names
    for name in sorted(names):
        assert (ROOT / "experiments" / f"{name}.py").exists(), name
        assert (ROOT / "experiments" / "results" / f"{name}.json").exists(), name
        assert (ROOT / "experiments" / "results" / f"{name}.png").exists(), name


def test_readme_headline_numbers_match_the_scaling_results():
    """The README's side-by-side numbers are the committed ``scaling.py --compare-only`` run's,
    to the digits quoted."""
    doc = json.loads((ROOT / "experiments" / "results" / "scaling_compare.json").read_text())
    ours, pin = doc["compare"]["ours"], doc["compare"]["pinocchio"]
    readme = (ROOT / "README.md").read_text()
    for value in (ours["single_s"], ours["vmap_per_state_s"], pin["single_s"], pin["loop_per_state_s"]):
        us = value * 1e6
        assert f"{us:.1f} µs" in readme or f"{us:.1f} and" in readme or f"{us:.0f} µs" in readme, us
