"""Issue 29: a fleet of bags on Ray (a real local Ray cluster of 2 CPUs, started as ``--executor ray`` starts it)
gives the local run's verdicts, one line per bag, and a rerun skips the bags already judged.

The one test of the suite that starts Ray (its start-up is slow): everything Ray is checked in it."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("ray.data")


def test_a_folder_of_bags_through_ray_gives_the_local_verdicts_and_resumes(tiny_model, tmp_path, capsys):
    from limbwatch.bags import write_joint_bag
    from limbwatch.cli import main
    from limbwatch.dataset import load_dataset

    data = tiny_model.parent / "data"
    bags = tmp_path / "fleet"
    infos = load_dataset(data).infos[:5]
    for k, info in enumerate(infos):  # three storages of the project's own writer
        from limbwatch.logs import read_log

        storage = ("mcap", "sqlite3", "ros1")[k % 3]
        write_joint_bag(read_log(info.path), bags / f"{info.path.stem}{'.bag' if storage == 'ros1' else ''}",
                        storage=storage)
    (bags / "broken.mcap").write_bytes(b"\x89MCAP0\r\n\x01garbage")  # a hostile bag: its one-line error
    local = tmp_path / "local.jsonl"
    assert main(["diagnose", str(tiny_model), str(bags), "--jsonl", str(local)]) == 2  # the broken bag: exit 2
    capsys.readouterr()
    out = tmp_path / "ray.jsonl"
    try:
        code = main(["diagnose", str(tiny_model), str(bags) + "/", "--executor", "ray", "--ray-cpus", "2",
                     "--jsonl", str(out), "--json"])
        printed = json.loads(capsys.readouterr().out)
        # resumable: only the bag without a verdict is tried again
        again = main(["diagnose", str(tiny_model), str(bags), "--executor", "ray", "--jsonl", str(out), "--json"])
        second = capsys.readouterr()
        insp = main(["inspect", str(bags), "--executor", "ray", "--json"])
        rows = json.loads(capsys.readouterr().out)
    finally:
        import ray

        ray.shutdown()
    assert code == 2 and again == 2
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    by_file = {r["file"]: r for r in lines[:6]}
    want = {r["file"]: r for r in map(json.loads, local.read_text().splitlines())}
    assert len(lines[:6]) == 6 and by_file == want  # every verdict (and score) the local run's, one line per bag
    assert sorted(r["file"] for r in printed) == sorted(want)
    assert "5 log(s) already judged" in second.err and [r["file"] for r in json.loads(second.out)] == \
        [str(bags / "broken.mcap")]
    broken = by_file[str(bags / "broken.mcap")]
    assert "broken.mcap" in broken["error"] and "\n" not in broken["error"]
    assert sum("verdict" in r for r in lines) == 5
    assert insp == 2 and len(rows) == 6 and sum("records" in r for r in rows) == 5
