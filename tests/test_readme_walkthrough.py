"""README's "Five minutes on a bag", command by command, on generated bags.

The block's first command (``simulate ... --format rosbag2 --out bags``) takes a minute or more of
physics; here the same layout is generated instead: ROS 2 bags (MCAP storage) of synthetic Minitaur trials
written by :func:`limbwatch.bags.write_joint_bag` (the writer ``simulate --format rosbag2`` uses), named as
the ``quick`` preset names its trials (``N/trial_000`` ... ``LF/trial_005`` ...). Every other command is
README's own line, run through the real command line.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from limbwatch.cli import main

ROOT = Path(__file__).resolve().parent.parent


def walkthrough() -> list[list[str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- walk-through: tests/test_readme_walkthrough.py[^>]*-->\s*```sh\n(.*?)```", text, re.S)
    assert m, "README's walk-through block is marked for this test"
    cmds = []
    for line in m.group(1).splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line:
            cmds.append(shlex.split(line))
    return cmds


def _bags(root: Path) -> Path:
    from limbwatch.bags import write_joint_bag
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition

    plan = [(Condition.N, 5), (Condition.LF, 3), (Condition.RF, 3), (Condition.LB, 3), (Condition.RB, 3)]
    k = 0
    for cond, n in plan:
        for _ in range(n):
            trial = synthetic_trial(cond, seed=100 + k, duration_s=10.0)
            write_joint_bag(trial, root / cond.value / f"trial_{k:03d}")
            k += 1
    return root


def _expand(argv: list[str]) -> list[str]:
    out = []
    for a in argv:
        out.extend(sorted(str(p) for p in Path().glob(a)) if "*" in a else [a])
    return out


def test_readme_walkthrough_runs_on_bags(tmp_path, monkeypatch, capsys):
    cmds = walkthrough()
    assert cmds[0][:2] == ["limbwatch", "simulate"] and "--format" in cmds[0] and "rosbag2" in cmds[0]
    out_dir = cmds[0][cmds[0].index("--out") + 1]
    monkeypatch.chdir(tmp_path)
    _bags(tmp_path / out_dir)
    seen = {}
    for argv in cmds[1:]:
        assert argv[0] == "limbwatch"
        argv = _expand(argv[1:])
        code = main([*argv, "--json", f"step-{len(seen)}.json"])
        cap = capsys.readouterr()
        assert code == 0, (argv, cap.err)
        assert "Traceback" not in cap.err
        seen[argv[0] if argv[0] != "diagnose" or "--plot" not in argv else "plot"] = (
            json.loads(Path(f"step-{len(seen)}.json").read_text()), cap.out)

    rows, text = seen["inspect"]
    assert len(rows) == 5 and all(r["records"] > 0 and abs(r["rate_hz"] - 60) < 1 for r in rows)
    assert "trial_000" in text

    doc, text = seen["train"]
    assert Path(doc["model"]).is_dir() and doc["name"] == "winstats"  # intact logs only: the intact-only default
    assert set(doc["per_limb"]) == {"LF", "RF", "LB", "RB"}

    results, text = seen["diagnose"]
    assert len(results) == 17 and all("error" not in r for r in results)
    for r in results:  # each line says what to do and what the confidence means
        assert r["expected"] in ("N", "LF", "RF", "LB", "RB")
    assert "keep the normal gait" in text or "switch to" in text
    # trained on intact logs only: the legend says its limb confidence is a share of the window ratios
    assert "confidence (a model trained on intact logs only)" in text and "not a probability" in text
    assert re.search(r"\d+ of 17 labelled file\(s\) right", text)
    # trained on intact logs alone, it names every lost limb of these synthetic bags (none of them seen), and the
    # intact bag it was not trained or validated on stays N; 4 intact bags were its training and validation
    assert [r["file"] for r in results if not r["right"]] == []
    assert sum(bool(r["seen_in_training"]) for r in results) == 4
    assert "17 of 17 labelled file(s) right; on the 13 the model was not trained or validated on: 13 right" in text

    (one,), text = seen["plot"]
    png = Path(one["plot"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
