"""The command line: --help everywhere, --version, inspect on files and folders."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from limbwatch import __version__
from limbwatch.cli import build_parser, main
from limbwatch.dataset import write_manifest
from limbwatch.logs import write_log

from helpers import synthetic_trial


def test_version(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["--version"])
    assert ei.value.code == 0
    assert capsys.readouterr().out.strip() == f"limbwatch {__version__}"


def test_every_command_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert "inspect" in sub.choices
    for name in sub.choices:
        with pytest.raises(SystemExit) as ei:
            main([name, "--help"])
        assert ei.value.code == 0
        assert "usage: limbwatch " + name in capsys.readouterr().out


def _folder(tmp_path, manifest: bool):
    root = tmp_path / ("with" if manifest else "without")
    trial, _ = synthetic_trial(stand_s=2, pronk_s=4)
    if manifest:
        write_log(trial, root / "a.txt")
        write_log(trial, root / "b.txt")
        write_manifest(root / "manifest.csv", [{"file": "a.txt", "condition": "N"},
                                                {"file": "b.txt", "condition": "LB", "fault_time_ms": 7000}])
    else:
        write_log(trial, root / "RF" / "x.txt")
        write_log(trial, root / "loose.txt")
    return root


def test_inspect_json_on_folders_with_and_without_manifest_and_files(tmp_path, capsys):
    with_m = _folder(tmp_path, True)
    without = _folder(tmp_path, False)
    bad = tmp_path / "bad.txt"
    bad.write_bytes(b"\x00\x01 nothing here\n")
    # one input failed: exit 2 (the rule of every command over several inputs), the others still reported
    assert main(["inspect", "--json", str(with_m), str(without), str(without / "RF" / "x.txt"), str(bad)]) == 2
    cap = capsys.readouterr()
    rows = json.loads(cap.out)  # --json alone: stdout is one JSON document, the table went to stderr
    assert f"limbwatch: error: {bad}: no records" in cap.err
    assert len(rows) == 6
    keys = {"file", "condition", "duration_s", "rate_hz", "records", "gaps", "skipped", "skipped_by_reason",
            "in_motion_s"}
    good = [r for r in rows if "error" not in r]
    assert len(good) == 5
    for r in good:
        assert keys <= set(r)
        assert abs(r["rate_hz"] - 60) < 0.5 and r["records"] == 4 * 480 and r["skipped"] == 0
        assert 3.0 <= r["in_motion_s"] <= 5.0
        assert 7.9 <= r["duration_s"] <= 8.0
    conds = [r["condition"] for r in good]
    assert conds == ["N", "LB", "RF", None, "RF"]  # folder files sorted: RF/x.txt, loose.txt
    assert rows[1]["fault_time_ms"] == 7000
    assert "error" in rows[5] and "bad.txt" in rows[5]["error"] and "no" in rows[5]["error"]


def test_inspect_table_and_exit_code_when_nothing_reads(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("hello\n")
    assert main(["inspect", str(bad)]) == 2  # bad input
    cap = capsys.readouterr()
    assert f"limbwatch: error: {bad}: no records" in cap.err and "error" not in cap.out  # errors to stderr


def test_malformed_manifest_is_reported_per_folder(tmp_path, capsys):
    root = _folder(tmp_path, True)
    (root / "manifest.csv").write_text("file,condition\na.txt,Q\n")
    main(["inspect", "--json", str(root)])
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["error"].endswith("row 2: unknown condition 'Q' (expected N, LF, RF, LB or RB)")


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "limbwatch.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and __version__ in out.stdout
