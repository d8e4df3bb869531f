"""A fleet of bags diagnosed through Ray (issue 29): every verdict equal to the local run's, and bags/s against
the Ray cluster's workers (a local Ray cluster of 1, then 2 CPUs: ``--executor ray --ray-cpus N``).

The bags are the project's own writer's (rosbag2 MCAP), of synthetic trials (``_synthetic``, seeds
apart, so no two bags are alike), judged by the default model trained on a separate synthetic set. Each
run reads without the Parquet cache (``--no-cache``: the read is part of the work), in its own process
as a user runs it; Ray's start-up is in the wall time of a run, and reported apart."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    from benchmarks.common import Section
except ImportError:  # run as a script
    from common import Section

ROOT = Path(__file__).resolve().parent.parent


def _make(root: Path, n_bags: int) -> tuple[Path, Path]:
    from limbwatch.bags import write_joint_bag
    from limbwatch.cli import main
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.limbs import Condition
    from limbwatch.logs import read_log

    train = write_synthetic_dataset(root / "train", seed=1, duration_s=8.0, trials_per_condition={
        Condition.N: 4, Condition.LF: 2, Condition.RF: 2, Condition.LB: 2, Condition.RB: 2})
    assert main(["train", str(train), "--out", str(root / "model"), "--seed", "0"]) == 0
    per = max(1, n_bags // 5)
    logs = write_synthetic_dataset(root / "logs", seed=100, duration_s=4.0, trials_per_condition={
        c: per for c in (Condition.N, Condition.LF, Condition.RF, Condition.LB, Condition.RB)})
    bags = root / "bags"
    for info in load_dataset(logs).infos[:n_bags]:
        write_joint_bag(read_log(info.path), bags / info.path.stem)
    return root / "model", bags


def _run(model: Path, bags: Path, out: Path, *extra: str) -> tuple[float, list[dict]]:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "limbwatch", "diagnose", str(model), str(bags), "--no-cache",
                    "--jsonl", str(out), *extra], env=env, check=False, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, [json.loads(x) for x in out.read_text().splitlines()]


def _ray_start_s(cpus: int) -> float:
    code = ("import time,ray;t=time.perf_counter();ray.init(num_cpus=%d,include_dashboard=False,"
            "log_to_driver=False);ray.get(ray.remote(lambda:1).remote());print(time.perf_counter()-t)" % cpus)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    try:
        return float(r.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return float("nan")


def run(small: bool = False) -> list[Section]:
    n = 100 if small else 1000
    sec = Section(f"A fleet of bags through Ray (issue 29): {n} bags, diagnose --executor ray")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        model, bags = _make(root, n)
        n_bags = len(list(bags.iterdir()))
        sec.add("bags", f"{n_bags} rosbag2 MCAP bags, 4 s at 60 Hz each (synthetic trials, one model)")
        t_local, local = _run(model, bags, root / "local.jsonl")
        want = {r["file"]: r for r in local}
        sec.add("local (one process)", n_bags / t_local, "bags/s", "", f"{t_local:.1f} s wall")
        rates = {}
        for cpus in (1, 2):
            t, got = _run(model, bags, root / f"ray{cpus}.jsonl", "--executor", "ray", "--ray-cpus", str(cpus))
            same = sum(1 for r in got if want.get(r["file"]) == r)
            rates[cpus] = n_bags / t
            sec.add(f"Ray, local cluster of {cpus} worker CPU(s)", n_bags / t, "bags/s", "",
                    f"{t:.1f} s wall; {same}/{n_bags} results equal to the local run's")
        sec.add("scaling, 2 workers / 1 worker", rates[2] / rates[1], "x", "", "ideal 2x on 2 free cores")
        sec.add("Ray start-up (init + first task, 2 CPUs)", _ray_start_s(2), "s", "", "in each Ray run's wall time")
        sec.add("machine load (1 min) at the end", os.getloadavg()[0], "", "", f"{os.cpu_count()} cores")
    return [sec]


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    for s in run(ap.parse_args().small):
        print(s.title)
