"""``benchmarks/run.py --splice``: a section re-run alone replaces its old version; the others stay."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.common import Section  # noqa: E402
from benchmarks.run import _splice, render  # noqa: E402


def test_splice_replaces_the_rerun_section_keeps_the_others_and_says_so(tmp_path):
    a, b = Section("A"), Section("B")
    a.add("x", 1.0, "s")
    b.add("y", 2.0, "s")
    b.table("t", ["h"], [["old"]])
    old = {"meta": {"date": "2026-01-01 00:00 UTC", "small": False, "machine": {"cpu": "c", "cores": 2,
                    "python": "3.11", "platform": "p"}, "wall_s": 100.0},
           "sections": [{"title": s.title, "rows": [r.__dict__ for r in s.rows], "notes": s.notes,
                         "tables": [{"caption": c, "header": h, "rows": r} for c, h, r in s.tables]} for s in (a, b)]}
    (tmp_path / "B.json").write_text(json.dumps(old))
    new_b, c = Section("B"), Section("C")
    new_b.add("y", 3.0, "s")
    secs, meta = _splice(tmp_path / "B.json", [new_b, c], {"date": "2026-02-02 00:00 UTC", "wall_s": 5.0},
                         ["bench_b", "bench_c"])
    assert [s.title for s in secs] == ["A", "B", "C"]
    assert secs[0].rows[0].value == 1.0 and secs[1].rows[0].value == 3.0 and not secs[1].tables
    md = render(secs, meta)
    assert "on 2026-01-01 00:00 UTC in one run" in md
    assert "Re-run alone on 2026-02-02 00:00 UTC" in md and "*B*, *C*" in md
    # the spliced result written back; a second splice of B keeps the note for C only
    (tmp_path / "B.json").write_text(json.dumps({"meta": meta, "sections": [
        {"title": s.title, "rows": [r.__dict__ for r in s.rows], "notes": s.notes,
         "tables": [{"caption": c, "header": h, "rows": r} for c, h, r in s.tables]} for s in secs]}))
    other = {"cpu": "d", "cores": 2, "python": "3.11", "platform": "p"}
    secs3, meta3 = _splice(tmp_path / "B.json", [new_b], {"date": "2026-03-03 00:00 UTC", "wall_s": 1.0,
                                                          "machine": other}, ["bench_b"])
    assert [s.title for s in secs3] == ["A", "B", "C"]
    assert [(x["date"], x["titles"]) for x in meta3["spliced"]] == [
        ("2026-02-02 00:00 UTC", ["C"]), ("2026-03-03 00:00 UTC", ["B"])]
    # a re-run on another machine says which; one on the header's machine (or with no record) does not
    md3 = render(secs3, meta3)
    assert "Re-run alone on 2026-03-03 00:00 UTC on d, 2 cores (1 s" in md3
    assert "Re-run alone on 2026-02-02 00:00 UTC (5 s" in md3
    secs4, meta4 = _splice(tmp_path / "B.json", [new_b], {"date": "2026-04-04 00:00 UTC", "wall_s": 2.0,
                                                          "machine": meta["machine"]}, ["bench_b"])
    assert "Re-run alone on 2026-04-04 00:00 UTC (2 s" in render(secs4, meta4)
