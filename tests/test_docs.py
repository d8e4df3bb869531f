"""The documents a user reads: links that resolve in a clone, no path of one machine, the input contract."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").glob("*.md"))]
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _relative_links(doc: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", doc.read_text(encoding="utf-8"), flags=re.S)  # not code blocks
    return [m for m in _LINK.findall(text) if not re.match(r"^[a-z][a-z0-9+.-]*:|^#|^mailto:", m)]


@pytest.mark.parametrize("doc", [d for d in DOCS if d.name != "BENCHMARKS.md"], ids=lambda d: d.name)
def test_every_relative_link_resolves_inside_the_repository(doc):
    links = _relative_links(doc)
    for link in links:
        target = (doc.parent / link.split("#")[0]).resolve()
        assert target.is_relative_to(ROOT), f"{doc.name}: {link} points outside the repository"
        assert target.exists(), f"{doc.name}: {link} does not exist"


def test_readme_links_the_input_contract_and_the_docs():
    links = _relative_links(ROOT / "README.md")
    assert "docs/log-format.md" in links
    assert all(f"docs/{d.name}" in links for d in (ROOT / "docs").glob("*.md"))


def test_readme_is_a_guide_of_at_most_200_lines():
    """A newcomer's page: install, a walk-through, the library recipe, links; the measurements are in
    docs/results.md."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    heads = re.findall(r"^## (.+)$", text, re.M)
    assert heads[:4] == ["Install", "Five minutes on a bag", "Library", "How well it works"], heads
    assert "docs/results.md" in _relative_links(ROOT / "README.md")
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "dated re-runs belong in git, not in README"


def test_readme_names_every_extra_and_how_to_install():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "pip install ." in text and "make demo" in text and "make test" in text
    for extra in extras:
        assert f"`{extra}`" in text, extra


@pytest.mark.parametrize("doc", [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))], ids=lambda d: d.name)
def test_documents_speak_to_users_not_to_issue_numbers(doc):
    found = re.findall(r"\bissues? \d+|\bissue-\d+|#\d{2,}\b", doc.read_text(encoding="utf-8"))
    assert not found, f"{doc.name} cites issues a reader cannot open: {found}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda d: d.name)
def test_no_document_names_a_path_of_one_machine(doc):
    text = doc.read_text(encoding="utf-8")
    found = re.findall(r"(?<![\w.~-])/(?:work|tmp|root|home|Users|mnt|scratch)/[^\s`)'\"]*", text)
    assert not found, f"{doc.name} names paths a reader does not have: {found}"


def test_the_log_format_doc_holds_the_spec_and_says_whose_it_is():
    doc = (ROOT / "docs" / "log-format.md").read_text(encoding="utf-8")
    assert "mirrors the team's shared input contract" in doc
    head, _, ours = doc.partition("## How limbwatch reads it (not part of the spec)")
    assert ours, "limbwatch's own reading rules are kept apart from the spec's text"
    for must in ("limb,time_ms,position_m,velocity_mps,current_alpha_A,current_beta_A",
                 "0 = left-front (LF), 1 = left-back (LB), 2 = right-front (RF), 3 = right-back (RB)",
                 "file,condition,trial,speed_mps,distance_m,policy,fault_time_ms", "Nominal rate 60 Hz per limb"):
        assert must in head
    from limbwatch.trial import SKIP_REASONS

    for reason in SKIP_REASONS:  # every reason the reader counts is explained
        assert f"| `{reason}` |" in ours


def _readme_recipe() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- recipe: tests/test_docs.py runs this block[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert m, "README's Library section starts with the recipe block"
    return m.group(1)


def test_the_readme_recipe_is_about_ten_lines():
    lines = [ln for ln in _readme_recipe().splitlines() if ln.strip() and not ln.startswith("import ")]
    assert len(lines) <= 12, lines


def test_the_readme_recipe_runs(quick_dataset, tmp_path, monkeypatch, capsys):
    """read -> train -> save -> load -> diagnose -> monitor, as README shows it, on the tests' `quick` data
    (the same preset and seed as README's ``data/quick``); LF/trial_005 is in the test split (seed 0)."""
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "quick").symlink_to(quick_dataset, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_readme_recipe(), "README.md (Library)", "exec"), ns)
    import limbwatch as lw
    from limbwatch.detect.bundle import read_bundle_json

    assert {p.name for p in (tmp_path / "model").iterdir()} >= {"bundle.json", "weights.safetensors",
                                                                  "diagnoser.json"}
    meta = read_bundle_json(tmp_path / "model")
    assert "LF/trial_005.txt" in {p["file"] for p in meta["data"]["parts"]["test"]}  # held out from training
    assert isinstance(ns["model"], lw.Model) and ns["model"].calibrated
    assert ns["result"].verdict is lw.Verdict.LF  # the lost limb, named on a trial the model never saw
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("LF ")  # the recipe's print
    changes = [ln.split("verdict ")[1].split()[0] for ln in lines[1:] if " verdict " in ln]
    assert changes and changes[-1] == "LF"  # the monitor, tick by tick, ends on the same limb
