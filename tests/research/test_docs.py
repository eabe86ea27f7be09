"""The README and docs/ point only at things that exist: relative links, and repository paths written as code."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "docs").glob("results/*/report.md")),
]
#: The grids whose committed report (``make report-docs GRID=...``) sits in docs/results/<grid>/.
REPORTED_GRIDS = sorted(p.parent.name for p in (ROOT / "docs").glob("results/*/report.md"))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
# `path/to/file.ext` or `dir/` in backticks, starting with a top-level folder of this repository.
TOP_LEVEL = ("sb3_dsr", "envs", "tests", "benchmarks", "hyperparams", "docs", "results", ".ci")
CODE_PATH = re.compile(r"`((?:" + "|".join(re.escape(t) for t in TOP_LEVEL) + r")/[\w./-]*)`")


def _targets(page: Path) -> list[tuple[str, Path]]:
    text = page.read_text()
    found = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the same page
        found.append((target, (page.parent / target.split("#")[0]).resolve()))
    for path in CODE_PATH.findall(text):
        path = path.rstrip(".")
        if any(ch in path for ch in "*<>{}"):
            continue  # a pattern, not a path
        found.append((path, (ROOT / path).resolve()))
    return found


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_and_repository_path_exists(page: Path) -> None:
    missing = [target for target, path in _targets(page) if not path.exists()]
    assert not missing, f"{page.relative_to(ROOT)} points at what does not exist: {missing}"


def test_readme_is_a_landing_page() -> None:
    assert (ROOT / "README.md").stat().st_size < 12_000
    assert all(page.stat().st_size > 0 for page in PAGES)


@pytest.mark.parametrize("grid", REPORTED_GRIDS)
def test_committed_report_is_what_make_report_docs_makes_from_the_committed_results(grid, tmp_path, monkeypatch):
    from sb3_dsr.experiments import report, toy_grids

    monkeypatch.chdir(ROOT)
    if grid in toy_grids.TOY_GRIDS:  # the toy grids' report is one page, from results/<grid>/runs.jsonl
        made_text = toy_grids.report(toy_grids.TOY_GRIDS[grid], ROOT / "results")
        assert made_text == (ROOT / "docs" / "results" / grid / "report.md").read_text(), (
            f"docs/results/{grid}/report.md is not what results/{grid} gives now: run `make report-docs GRID={grid}`"
        )
        return  # the report names its input as the Makefile gives it: results/<grid>
    from sb3_dsr.experiments.grids import report_inputs

    made = report.write_report(report_inputs(grid), tmp_path, grid=grid)
    committed = ROOT / "docs" / "results" / grid
    assert made.read_text() == (committed / "report.md").read_text(), (
        f"docs/results/{grid}/report.md is not what results/{grid} gives now: run `make report-docs GRID={grid}`"
    )
    pictures = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pictures == sorted(p.name for p in committed.glob("*.png")), f"run `make report-docs GRID={grid}`"
