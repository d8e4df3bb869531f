"""The conventions every ``limbwatch`` subcommand shares (:mod:`limbwatch.workflow.cli.common`).

The generic checks iterate over the subcommands the parser registers, so a subcommand added later is
covered without touching this file: global options before or after it, ``--json [FILE]``, errors on
standard error with no traceback, an option that does not apply refused. The checks that need inputs
(several files, one bad; a log told by its content; the same profiles in help and errors) run on the
commands over files.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest

from limbwatch.cli import build_parser, main
from limbwatch.workflow.cli import parse_args


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


SUBCOMMANDS = sorted(_subparsers())


def _missing_args(name: str, root: Path) -> list[str]:
    """A command line of ``name`` whose every path (positional or required option) does not exist."""
    p = _subparsers()[name]
    argv = [name]
    for a in p._actions:
        if a.option_strings:
            if a.required:
                argv += [a.option_strings[0], str(root / f"missing-{a.dest}")]
            continue
        if a.dest in ("help",) or isinstance(a, argparse._SubParsersAction):
            continue
        if a.choices:
            argv.append(list(a.choices)[0])
        elif a.nargs in ("+", "*"):
            argv += [str(root / f"missing-{a.dest}-1"), str(root / f"missing-{a.dest}-2")]
        elif a.nargs != "?":
            argv.append(str(root / f"missing-{a.dest}"))
    return argv


def test_the_parser_registers_the_known_subcommands():
    assert {"inspect", "simulate", "train", "evaluate", "report", "export", "diagnose", "compare",
            "monitor"} <= set(SUBCOMMANDS)


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_global_options_before_or_after_the_subcommand(name, tmp_path):
    rest = _missing_args(name, tmp_path)[1:]
    before = parse_args(["--profile", "unitree-go1", "--topic", "/js", name, *rest])
    after = parse_args([name, *rest, "--profile", "unitree-go1", "--topic", "/js"])
    middle = parse_args([name, "--profile", "unitree-go1", *rest, "--topic", "/js"])
    for ns in (before, after, middle):
        assert (ns.command, ns.profile, ns.topic) == (name, "unitree-go1", "/js")
    plain = parse_args([name, *rest])
    assert getattr(plain, "profile", None) is None and getattr(plain, "topic", None) is None


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_json_takes_an_optional_file(name, tmp_path):
    rest = _missing_args(name, tmp_path)[1:]
    assert parse_args([name, *rest, "--json"]).json == "-"  # stdout
    assert parse_args([name, "--json", *rest]).json == "-"  # the next word is the command's, not a FILE
    assert parse_args([name, *rest, "--json", str(tmp_path / "out.json")]).json == str(tmp_path / "out.json")
    assert parse_args([name, *rest, f"--json={tmp_path / 'out.txt'}"]).json == str(tmp_path / "out.txt")
    assert parse_args([name, *rest]).json is None
    helptext = _subparsers()[name].format_help()
    assert "--json [FILE]" in helptext and "--profile" in helptext and "--topic" in helptext


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_missing_inputs_are_an_error_on_stderr_without_traceback(name, tmp_path, capsys):
    argv = _missing_args(name, tmp_path)
    code = main(argv)
    cap = capsys.readouterr()
    if code == 0 and not any(str(tmp_path) in a for a in argv):  # a command that needs no input (layout)
        assert cap.out and "error" not in cap.err and not any(tmp_path.iterdir()), (name, cap.err)
        return
    assert code in (1, 2, 3, 4), (name, code)
    assert "limbwatch: error: " in cap.err, (name, cap.err)
    assert "Traceback" not in cap.err + cap.out and "error" not in cap.out, (name, cap.out)
    assert not any(tmp_path.iterdir()), f"{name} wrote something for inputs that do not exist"


def test_an_option_that_does_not_apply_is_an_error(tmp_path, capsys, sample_log):
    """--profile on a command that reads no log, on a gait log (text); --topic on a joint CSV."""
    for argv in (["--profile", "a1", "simulate", "--preset", "tiny", "--out", str(tmp_path / "d")],
                 ["export", str(tmp_path / "m"), "--onnx", "--topic", "/x"]):
        assert main(argv) == 2, argv
        assert "does not apply to `limbwatch " in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    assert main(["inspect", str(sample_log), "--profile", "nosuch.toml"]) == 2
    assert "--profile applies to joint logs" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sample_log() -> Path:
    from limbwatch import __file__ as pkg

    return Path(pkg).parent / "data" / "sample_trial.txt"


def test_help_and_errors_list_the_same_profiles(tmp_path, capsys):
    from limbwatch.profiles import shipped_profiles

    top = build_parser().format_help().replace("\n", " ")
    top = " ".join(top.split())
    for name in shipped_profiles():
        assert name in top, name
    # a joint CSV whose joints fit no profile: the error lists the profiles
    csv = tmp_path / "bot.csv"
    csv.write_text("time_ms,XX_elbow_q\n0,1\n10,1\n")
    assert main(["inspect", str(csv)]) == 2
    err = capsys.readouterr().err
    listed = [n for n in shipped_profiles() if n in err]
    assert listed == list(shipped_profiles()), err


# ------------------------------------------------------------------ several inputs: one exit rule
@pytest.fixture(scope="module")
def inputs(tmp_path_factory, sample_log) -> dict:
    root = tmp_path_factory.mktemp("conv")
    good = root / "N" / "good.txt"
    good.parent.mkdir()
    shutil.copy(sample_log, good)
    bad = root / "bad.txt"
    bad.write_text("hello\nnot a record\n")
    return {"good": good, "bad": bad, "root": root}


def _one_good_one_bad(name: str, inputs: dict, model: Path) -> list[str] | None:
    """A command line of ``name`` over a good and a bad log (None: the command takes no list of logs)."""
    p = _subparsers()[name]
    positionals = [a for a in p._actions if not a.option_strings and a.dest != "help"]
    many = [a for a in positionals if a.nargs in ("+", "*")]
    others = [a for a in positionals if a not in many]
    if len(many) != 1 or any(a.dest != "model" for a in others) or "MODEL" in str(many[0].metavar or ""):
        return None
    argv = [name] + [str(model) for _ in others] + [str(inputs["good"]), str(inputs["bad"])]
    return argv


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_several_inputs_one_failed_exit_2_the_others_reported(name, inputs, request, capsys):
    if _one_good_one_bad(name, inputs, Path("m")) is None:
        pytest.skip(f"{name} takes no list of logs")
    argv = _one_good_one_bad(name, inputs, request.getfixturevalue("tiny_model"))
    capsys.readouterr()  # what building the fixture printed
    assert main([*argv, "--json"]) == 2
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert [r["file"] for r in doc] == [str(inputs["good"]), str(inputs["bad"])]
    assert "error" not in doc[0] and "error" in doc[1]
    assert f"limbwatch: error: {inputs['bad']}" in cap.err and "Traceback" not in cap.err
    assert main(argv) == 2  # the same rule without --json; the error on stderr, the good input on stdout
    cap = capsys.readouterr()
    assert "good.txt" in cap.out and "bad.txt" not in cap.out and "bad.txt" in cap.err


def test_the_list_commands_are_checked():
    names = [n for n in SUBCOMMANDS if _one_good_one_bad(n, {"good": "g", "bad": "b"}, Path("m"))]
    assert {"inspect", "diagnose"} <= set(names)


# ------------------------------------------------------------------ logs told by their content
def test_a_log_is_told_by_its_content_not_its_name(tmp_path, sample_log, capsys):
    renamed = tmp_path / "capture.mcap"  # a gait log named like an MCAP file
    shutil.copy(sample_log, renamed)
    as_csv = tmp_path / "trial.csv"
    shutil.copy(sample_log, as_csv)
    meta = tmp_path / "metadata.yaml"
    meta.write_text("rosbag2_bagfile_information:\n  version: 5\n")
    pj = tmp_path / "plotjuggler.csv"
    pj.write_text("__time,/joint_states/position.0,/joint_states/position.1\n0.0,0.1,0.2\n")
    zipped = tmp_path / "logs.txt"
    zipped.write_bytes(b"PK\x03\x04" + b"\x00" * 40)
    banner = tmp_path / "banner.txt"  # a boot banner with commas before the records: still a gait log
    banner.write_bytes(b"Minitaur SDK, build 2.1, serial 115200\n" + sample_log.read_bytes())
    assert main(["inspect", "--json", str(renamed), str(as_csv), str(meta), str(pj), str(zipped), str(banner)]) == 2
    cap = capsys.readouterr()
    rows = json.loads(cap.out)
    assert rows[0]["records"] == rows[1]["records"] == rows[5]["records"] > 0  # read as the gait logs they are
    assert "metadata.yaml of a rosbag2 bag: give the bag's folder" in rows[2]["error"]
    assert "neither a gait log's" in rows[3]["error"] and "PlotJuggler" in rows[3]["error"]
    assert "a ZIP archive, not a log" in rows[4]["error"]


def test_a_renamed_mcap_is_read_as_mcap(tmp_path, capsys):
    from limbwatch.bags import write_joint_bag
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition

    trial = synthetic_trial(Condition.N, seed=3, duration_s=3.0)
    bag = tmp_path / "bag"
    write_joint_bag(trial, bag)
    mcap = next(bag.glob("*.mcap"))
    renamed = tmp_path / "trial.txt"
    shutil.copy(mcap, renamed)
    assert main(["inspect", "--json", str(bag), str(renamed)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["records"] == rows[1]["records"] > 0


# ------------------------------------------------------------------ progress: on a terminal only
def test_progress_bars_only_on_a_terminal(monkeypatch, tmp_path, sample_log, capsys):
    import io
    import sys

    from limbwatch import progress

    files = []
    for k in range(3):
        files.append(tmp_path / f"t{k}.txt")
        shutil.copy(sample_log, files[-1])
    assert main(["inspect", "--no-cache", *map(str, files)]) == 0
    err = capsys.readouterr().err
    assert "%|" not in err and "\r" not in err  # not a terminal: no bar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    progress.enable(True)
    try:
        assert list(progress.bar(range(5), desc="reading")) == list(range(5))
    finally:
        progress.enable(False)
    assert "reading:" in tty.getvalue() and "/5 [" in tty.getvalue()  # a tqdm bar of the 5 items
    tty2 = Tty()
    monkeypatch.setattr(sys, "stderr", tty2)
    assert list(progress.bar(range(5), desc="reading")) == list(range(5))  # the library alone: quiet
    assert tty2.getvalue() == ""


def test_evaluate_several_models_one_failed_exit_2_the_other_reported(tiny_model, tmp_path, capsys):
    bad = tmp_path / "bad-model"
    bad.mkdir()
    (bad / "bundle.json").write_text("{not json")
    data = tiny_model.parent / "data"
    assert main(["evaluate", str(tiny_model), str(bad), str(data), "--json"]) == 2
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert list(doc["models"]) == ["model"] and "per_limb" in doc["models"]["model"]
    assert list(doc["errors"]) == [str(bad)] and "bundle.json" in doc["errors"][str(bad)]
    assert f"limbwatch: error: {bad}" in cap.err and "Traceback" not in cap.err
    assert main(["evaluate", str(bad), str(data)]) == 3  # the only model failed: its own exit code (model)
