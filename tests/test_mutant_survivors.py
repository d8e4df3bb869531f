"""Boundaries the readers' tests let a mutant through (the hand-made mutation run: each test fails on its mutant).

- a value beyond float32 but within ten times its maximum is not a record (``abs(x) <= MAX_ABS_VALUE``);
- a line one character over ``MAX_LINE_CHARS`` is never a record, however well-formed its start;
- a joint CSV's time column is told case-insensitively (``TIME_MS``);
- a ``profile.toml`` two folders up (``robot/profile.toml`` beside ``robot/N/trial.csv``) is found;
- a JointState message 1 ms back in time is ``time_backwards`` (not only one far back).

The sixth survivor, ``back = t[out] <= prev_kept[out]`` for ``<`` in the text reader's time order, is an
equivalent mutant: a record whose time equals the previous kept one and is not above the next kept one always
extends the longest non-decreasing run, so it is never among the dropped records the comparison judges.
"""

from __future__ import annotations

from limbwatch.logs import MAX_ABS_VALUE, MAX_LINE_CHARS, Record, parse_line
from limbwatch.readers import PROFILE_FILE, joint_profile, sniff


def test_a_value_past_float32_is_not_a_record_even_within_ten_times_its_maximum():
    assert isinstance(parse_line(b"0,100,0.1,0.2,0.3,0.4"), Record)
    assert parse_line(f"0,100,0.1,0.2,0.3,{2 * MAX_ABS_VALUE:.6e}".encode()) == "non_finite"
    assert isinstance(parse_line(f"0,100,0.1,0.2,0.3,{MAX_ABS_VALUE / 2:.6e}".encode()), Record)


def test_a_line_one_character_over_the_limit_is_never_a_record():
    head = b"0,100,0.1,0.2,0.3,0."
    fits = head + b"1" * (MAX_LINE_CHARS - len(head))
    assert len(fits) == MAX_LINE_CHARS and isinstance(parse_line(fits), Record)
    over = fits + b"1"
    assert not isinstance(parse_line(over), Record)


def test_a_joint_csvs_time_column_is_told_whatever_its_case(tmp_path):
    for name in ("time_ms", "TIME_MS", "Time_s"):
        p = tmp_path / f"{name}.csv"
        p.write_text(f"{name},FL_hip_q_rad\n0,0.1\n")
        assert sniff(p) == "joint-csv", name


def test_a_profile_two_folders_up_is_found_and_none_further(tmp_path):
    robot = tmp_path / "robot"
    (robot / "N").mkdir(parents=True)
    log = robot / "N" / "trial.csv"
    assert joint_profile(log) is None
    (robot / PROFILE_FILE).write_text("")
    assert joint_profile(log) == str(robot / PROFILE_FILE)
    deeper = robot / "N" / "more" / "trial.csv"
    assert joint_profile(deeper) is None  # its parent's parent is robot/N: three folders up is not looked at


def test_a_joint_state_message_a_millisecond_back_is_time_backwards_and_a_tied_one_kept():
    """The bag reader's and the streaming sources' time rule (a mutant allowing a small step back survived)."""
    import numpy as np

    from limbwatch.bags import JointMapper, bag_profile

    prof = bag_profile("a1")
    names = [j for m in prof.limbs for _, j in m.joints]
    zeros = np.zeros(len(names))
    mapper = JointMapper(prof)
    first = mapper.map(names, 100.0, zeros, zeros, zeros)
    assert len(first) == len(prof.limbs) and all(not isinstance(v, str) for _, v in first)
    back = [v if isinstance(v, str) else "a record" for _, v in mapper.map(names, 99.0, zeros, zeros, zeros)]
    assert back == ["time_backwards"] * len(prof.limbs)
    assert all(not isinstance(v, str) for _, v in mapper.map(names, 100.0, zeros, zeros, zeros))  # tied: kept
