"""Datasets, manifests, splits, the cache and the robot-at-rest rule."""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.cache import TrialCache
from limbwatch.dataset import load_dataset, write_manifest
from limbwatch.errors import DatasetError
from limbwatch.limbs import Condition
from limbwatch.logs import read_log, write_log
from limbwatch.motion import MotionRule, in_motion
from limbwatch.splits import split_samples, split_trials

from helpers import synthetic_trial


def _make_folder_dataset(root, counts):
    for c, (cond, n) in enumerate(counts.items()):
        for i in range(n):
            trial, _ = synthetic_trial(stand_s=0.5, pronk_s=1.0, seed=100 * c + i)
            write_log(trial, root / cond / f"{cond}_{i:02d}.txt")


def test_labels_from_parent_folders_and_unlabeled_files(tmp_path):
    _make_folder_dataset(tmp_path, {"N": 2, "LF": 1})
    write_log(synthetic_trial(seed=9)[0], tmp_path / "misc" / "free.txt")
    ds = load_dataset(tmp_path, cache=False)
    by_name = {i.path.name: i.condition for i in ds.infos}
    assert by_name == {"N_00.txt": Condition.N, "N_01.txt": Condition.N, "LF_00.txt": Condition.LF,
                       "free.txt": None}
    assert not ds.has_manifest
    assert len(ds.labeled()) == 3


def _manifest_dataset(tmp_path, rows_extra=()):
    for name in ("a.txt", "b.txt", "c.txt", "d.txt"):
        write_log(synthetic_trial(stand_s=0.5, pronk_s=0.5)[0], tmp_path / name)
    rows = [
        {"file": "a.txt", "condition": "N", "trial": "1", "speed_mps": 0.3},
        {"file": "b.txt", "condition": "RB", "trial": "2", "policy": "raibert"},
        {"file": "c.txt", "condition": "LF", "trial": "3", "fault_time_ms": 6000},
        *rows_extra,
    ]
    write_manifest(tmp_path / "manifest.csv", rows)


def test_manifest_is_read_with_fault_times(tmp_path):
    _manifest_dataset(tmp_path)
    ds = load_dataset(tmp_path, cache=False)
    assert ds.has_manifest
    info = {i.path.name: i for i in ds.infos}
    assert info["c.txt"].fault_time_ms == 6000 and info["c.txt"].is_midrun
    assert info["b.txt"].condition is Condition.RB and info["b.txt"].meta["policy"] == "raibert"
    assert info["a.txt"].row == 2


@pytest.mark.parametrize(
    "extra, message",
    [
        ({"file": "a.txt", "condition": "N"}, r"manifest\.csv:5: row 5: duplicate row for 'a\.txt'"),
        ({"file": "zz.txt", "condition": "N"}, r"manifest\.csv:5: row 5: file 'zz\.txt' does not exist"),
        ({"file": "d.txt", "condition": "XF"}, r"manifest\.csv:5: row 5: unknown condition 'XF'"),
    ],
    ids=["duplicate", "missing-file", "unknown-condition"],
)
def test_malformed_manifest_names_the_row(tmp_path, extra, message):
    _manifest_dataset(tmp_path, [extra])
    with pytest.raises(DatasetError, match=message):
        load_dataset(tmp_path, cache=False)


@pytest.mark.parametrize("value, message", [("abc", r"weak_limited_s 'abc' is not a number"),
                                            ("-1", r"weak_limited_s -1\.0 is negative")])
def test_a_bad_weak_ground_truth_names_the_row(tmp_path, value, message):
    """The simulator's ``weak_limited_s`` column (seconds a weak motor clipped) must be a number >= 0."""
    _manifest_dataset(tmp_path)
    lines = (tmp_path / "manifest.csv").read_text().splitlines()
    out = [lines[0] + ",fault,weak_limited_s"] + [ln + ",," for ln in lines[1:]]
    out.append("d.txt,LB,4,,,,,weak," + value)
    (tmp_path / "manifest.csv").write_text("\n".join(out) + "\n")
    with pytest.raises(DatasetError, match=r"manifest\.csv:5: row 5: " + message):
        load_dataset(tmp_path, cache=False)
    out[-1] = "d.txt,LB,4,,,,,weak,1.25"
    (tmp_path / "manifest.csv").write_text("\n".join(out) + "\n")
    info = {i.path.name: i for i in load_dataset(tmp_path, cache=False)}
    assert info["d.txt"].meta["weak_limited_s"] == "1.25" and info["a.txt"].meta["weak_limited_s"] == ""


def test_manifest_without_condition_column(tmp_path):
    (tmp_path / "manifest.csv").write_text("file,trial\na.txt,1\n")
    with pytest.raises(DatasetError, match=r"manifest\.csv:1: .*'condition'"):
        load_dataset(tmp_path, cache=False)


def test_split_by_trial_is_stratified_seeded_and_disjoint(tmp_path):
    _make_folder_dataset(tmp_path, {"N": 10, "LF": 5, "RF": 5, "LB": 3, "RB": 4})
    infos = load_dataset(tmp_path, cache=False).infos
    s = split_trials(infos, seed=7)
    assert s.mode == "by_trial"
    parts = [set(s.train), set(s.val), set(s.test)]
    assert not (parts[0] & parts[1]) and not (parts[0] & parts[2]) and not (parts[1] & parts[2])
    assert sum(map(len, parts)) == len(infos)
    for cond, n in {"N": 10, "LF": 5, "RB": 4, "LB": 3}.items():
        counts = [sum(1 for i in p if i.condition.value == cond) for p in parts]
        assert sum(counts) == n and min(counts) >= 1, (cond, counts)
    assert [sum(1 for i in p if i.condition is Condition.N) for p in parts] == [6, 2, 2]
    assert split_trials(infos, seed=7) == s
    assert split_trials(infos, seed=8) != s


def test_split_by_sample_is_labelled_replication_only():
    tr, va, te = split_samples(1000, seed=1)
    assert (len(tr), len(va), len(te)) == (600, 200, 200)
    assert len(np.unique(np.concatenate([tr, va, te]))) == 1000
    assert "REPLICATION ONLY" in (split_samples.__doc__ or "")


def test_in_motion_finds_the_known_standing_periods():
    for seed, (stand, pronk) in enumerate([(2.0, 4.0), (5.0, 10.0), (1.5, 3.0)]):
        trial, truth = synthetic_trial(stand_s=stand, pronk_s=pronk, seed=seed)
        moving = in_motion(trial)
        assert moving.shape == truth.shape
        # Agreement everywhere but within the half window at each edge of the gait.
        edge = int(MotionRule().window_s * 60)
        disagree = np.flatnonzero(moving != truth)
        bounds = np.flatnonzero(np.diff(truth.astype(int))) + 1
        assert all(min(abs(d - b) for b in bounds) <= edge for d in disagree), disagree
        assert abs(moving.sum() - truth.sum()) <= edge


def test_in_motion_standing_only_and_short_twitch():
    trial, _ = synthetic_trial(stand_s=3.0, pronk_s=0.3)  # a 0.3 s twitch is not a gait
    assert not in_motion(trial).any()


def test_cache_hits_match_the_parse_and_a_changed_file_misses(tmp_path):
    trial, _ = synthetic_trial(seed=4)
    p = tmp_path / "t.txt"
    write_log(trial, p)
    with p.open("a") as fh:
        fh.write("garbled \x07 line\n")
    cache = TrialCache(tmp_path / "cache")
    first = cache.read(p)
    second = cache.read(p)
    assert (cache.misses, cache.hits) == (1, 1)
    parsed = read_log(p)
    for limb in parsed.limbs:
        np.testing.assert_array_equal(second.records[limb].values, parsed.records[limb].values)
        np.testing.assert_array_equal(second.records[limb].time_ms, parsed.records[limb].time_ms)
        np.testing.assert_array_equal(second.records[limb].lines, parsed.records[limb].lines)
    assert second.report.to_dict() == first.report.to_dict()
    assert second.report.skipped_by_reason["text"] == 1
    assert second.channels == parsed.channels
    with p.open("a") as fh:
        fh.write("0,999999,0.1,0.1,0.1,0.1\n")
    third = cache.read(p)
    assert cache.misses == 2 and third.n_records == parsed.n_records + 1
    # A damaged entry is a miss, not a crash.
    for entry in (tmp_path / "cache").glob("*.parquet"):
        entry.write_bytes(b"not parquet")
    assert cache.read(p).n_records == third.n_records and cache.misses == 3


def test_an_index_of_another_parser_version_is_not_trusted(tmp_path, monkeypatch):
    """The stat index maps a file to its content key; a key made by another parser version names an entry that
    version wrote: a new version must parse again, not read it (it did, while the file's stamp was unchanged)."""
    import json

    import limbwatch.cache as cache_mod

    a, _ = synthetic_trial(seed=4)
    b, _ = synthetic_trial(seed=5)
    p, q = tmp_path / "a.txt", tmp_path / "b.txt"
    write_log(a, p)
    write_log(b, q)
    root = tmp_path / "cache"
    monkeypatch.setattr(cache_mod, "_INDEX_VERSION", "parser 0, bags 0")  # an older limbwatch's index ...
    old = TrialCache(root)
    old.read(q)
    index = json.loads((root / "index.json").read_text())
    # ... that says a.txt's content is b.txt's entry (as a key of another version would name another entry)
    index[str(p.resolve())] = [*[p.stat().st_size, p.stat().st_mtime_ns, p.stat().st_ino], index[str(q.resolve())][3]]
    (root / "index.json").write_text(json.dumps(index))
    monkeypatch.undo()
    new = TrialCache(root)
    got = new.read(p)
    assert new.misses == 1 and got.n_records == read_log(p).n_records
    np.testing.assert_array_equal(got.records[got.limbs[0]].values, read_log(p).records[got.limbs[0]].values)


def test_dataset_loads_through_the_cache(tmp_path):
    _make_folder_dataset(tmp_path / "d", {"N": 2})
    ds = load_dataset(tmp_path / "d", cache=tmp_path / "c")
    loaded = [t for _, t in ds.trials()]
    assert len(loaded) == 2 and ds.cache.misses == 2
    ds2 = load_dataset(tmp_path / "d", cache=tmp_path / "c")
    list(ds2.trials())
    assert ds2.cache.hits == 2


def test_dataset_pack_round_trip_and_invalidation(tmp_path):
    _make_folder_dataset(tmp_path / "d", {"N": 3, "RB": 2})
    cache_dir = tmp_path / "c"
    ds = load_dataset(tmp_path / "d", cache=cache_dir)
    first = ds.load_all()
    assert ds.cache.misses == 5
    ds2 = load_dataset(tmp_path / "d", cache=cache_dir)
    again = ds2.load_all()
    assert ds2.cache.misses == 0 and ds2.cache.hits == 5
    assert len(list((cache_dir / "packs").glob("*.parquet"))) == 1
    for a, b in zip(first, again, strict=True):
        assert a.source == b.source and a.report.to_dict() == b.report.to_dict()
        for limb in a.limbs:
            np.testing.assert_array_equal(a.records[limb].values, b.records[limb].values)
            np.testing.assert_array_equal(a.records[limb].time_ms, b.records[limb].time_ms)
    # Change one file: only it is parsed again, and the new content is what comes back.
    changed = ds.infos[0].path
    write_log(synthetic_trial(stand_s=0.5, pronk_s=0.7, seed=99)[0], changed)
    ds3 = load_dataset(tmp_path / "d", cache=cache_dir)
    third = ds3.load_all()
    assert ds3.cache.misses == 1
    assert third[0].n_records == read_log(changed).n_records != first[0].n_records
    assert len(list((cache_dir / "packs").glob("*.parquet"))) == 2


def test_atomic_write_gives_the_mode_of_a_plain_open(tmp_path):
    import os

    from limbwatch.fsutil import atomic_write_text

    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    atomic = tmp_path / "atomic.txt"
    atomic_write_text(atomic, "x")
    assert os.stat(atomic).st_mode & 0o777 == os.stat(plain).st_mode & 0o777
