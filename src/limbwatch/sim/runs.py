"""What the two simulators (the Minitaur's :mod:`limbwatch.sim.engine`, the A1's :mod:`limbwatch.sim.a1.engine`)
share: a trial's timeline on the spec, the gait statistics a run gathers for the validation, and the dataset
driver's parts (running the trials, writing their files as they come, the ``timing.json``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

from limbwatch.fsutil import atomic_write_text


class TrialTimeline:
    """A frozen spec dataclass's timeline: standing ``stand_before_s``, the gait ``gait_s``, standing
    ``stand_after_s``; a fault ``fault_time_s`` into the gait (``None``: the whole trial, when ``has_fault``);
    the controller clock ``boot_ms`` at the first logged tick; the random streams of ``(seed, index)``.

    A mixin without fields: the dataclass declares them."""

    @property
    def has_fault(self) -> bool:
        raise NotImplementedError

    @property
    def is_midrun(self) -> bool:
        """The fault happens during the gait (else, if any, it is there from the start)."""
        return self.has_fault and self.fault_time_s is not None

    @property
    def duration_s(self) -> float:
        return self.stand_before_s + self.gait_s + self.stand_after_s

    @property
    def fault_time_ms(self) -> int | None:
        """The controller time of a mid-run fault (the clock of the log)."""
        if not self.is_midrun:
            return None
        return int(self.boot_ms + round((self.stand_before_s + float(self.fault_time_s)) * 1000.0))

    def rng(self, stream: int = 0) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.index, stream])


class GaitStats:
    """What a run measures over the gait, step by step (steps ``k`` counted like ``gait_start``/``gait_stop``):
    the body's start and end positions, when it fell, its forward speed after the speed ramp, the motors' summed
    squared currents per limb."""

    def __init__(self, gait_start: int, gait_stop: int, ramp_steps: int, dt_s: float, fallen_up_z: float):
        self.gait_start, self.gait_stop, self.ramp_steps = gait_start, gait_stop, ramp_steps
        self.dt_s, self.fallen_up_z = dt_s, fallen_up_z
        self.start_pos = self.end_pos = None
        self.fell_at_s: float | None = None
        self.speeds: list[float] = []
        self.cur_sq = np.zeros(4)
        self.cur_n = 0

    def observe(self, k: int, body, cur_sq: Callable[[], np.ndarray], n_motors: int) -> None:
        """Step ``k``'s body state (before the step) and its currents: ``cur_sq()`` the (4,) per-limb sums of
        squares of ``n_motors`` motors each (called only during the gait)."""
        if k == self.gait_start:
            self.start_pos = body.position_m.copy()
        if k == self.gait_stop:
            self.end_pos = body.position_m.copy()
        if k >= self.gait_start and self.fell_at_s is None and body.up_z < self.fallen_up_z:
            self.fell_at_s = (k - self.gait_start) * self.dt_s
        if self.gait_start + self.ramp_steps <= k < self.gait_stop:
            self.speeds.append(body.forward_velocity_mps)
        if self.gait_start <= k < self.gait_stop:
            self.cur_sq += cur_sq()
            self.cur_n += n_motors

    def finish(self, body) -> None:
        """The run ended (``body``: its last state): a gait that never stopped ends there."""
        if self.end_pos is None:
            self.end_pos = body.position_m.copy()

    @property
    def upright(self) -> bool:
        return self.fell_at_s is None

    @property
    def distance_m(self) -> float:
        if self.start_pos is None:
            return 0.0
        return float(np.hypot(*(self.end_pos[:2] - self.start_pos[:2])))

    @property
    def forward_speed_mps(self) -> float:
        """The mean forward speed over the gait after the speed ramp."""
        return float(np.mean(self.speeds)) if self.speeds else 0.0

    @property
    def rms_current_a(self) -> np.ndarray:
        """(4,) per limb, over the gait, all its motors together."""
        return np.sqrt(self.cur_sq / max(self.cur_n, 1))


def quiet_pybullet_import() -> None:
    """Import PyBullet with file descriptor 1 sent to /dev/null: its C library prints a build banner there,
    into the command's output (a spawned worker's initializer; a no-op once imported or without PyBullet)."""
    import os
    import sys

    if "pybullet" in sys.modules:
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        try:
            import pybullet  # noqa: F401
        except ImportError:
            pass
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def run_local(one: Callable, specs: list, jobs: int, *args) -> Iterator[tuple]:
    """``one(spec, *args)`` of every spec: in this process in file order (``jobs <= 1``), else in ``jobs``
    spawned processes, longest gait first (better packing), as they finish."""
    if jobs <= 1:
        for spec in specs:
            yield one(spec, *args)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                             initializer=quiet_pybullet_import) as ex:
        futures = [ex.submit(one, s, *args) for s in sorted(specs, key=lambda s: -s.gait_s)]
        for f in as_completed(futures):
            yield f.result()


def write_results(results: Iterable[tuple], write: Callable[..., None], *, total: int, desc: str,
                  progress: bool = False) -> tuple[dict[int, dict], float]:
    """Write each result ``(index, data, summary, *extra)`` as it comes with ``write(index, data, *extra)``;
    ``(summaries by index, wall time s)``. ``progress``: a tqdm bar of ``total`` trials on standard error,
    drawn only when it is a terminal (none in a pipe or a CI log)."""
    import sys

    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, unit="trial", desc=desc, file=sys.stderr)
    summaries: dict[int, dict] = {}
    t0 = time.perf_counter()
    try:
        for index, data, summary, *extra in results:
            write(index, data, *extra)
            summaries[index] = summary
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return summaries, time.perf_counter() - t0


def write_csv(path: Path, rows: Iterable[Iterable]) -> None:
    """``rows`` (the header first) as a CSV with ``\n`` line ends, atomically."""
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    atomic_write_text(path, buf.getvalue())


def write_json(path: Path, obj: dict, *, sort_keys: bool = False) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=sort_keys) + "\n")


def timing_report(summaries: dict[int, dict], *, wall_s: float, jobs: int, executor: str | None = None,
                  steps: bool = False) -> dict:
    """``timing.json``: not part of the data (it would break byte-identical outputs), a file of its own.
    ``executor`` and the steps per second (``steps``) where the dataset's driver reports them."""
    sim_s = sum(s["sim_s"] for s in summaries.values())
    cpu_s = sum(s["wall_s"] for s in summaries.values())
    out: dict = {"wall_s": round(wall_s, 2), "jobs": jobs}
    if executor is not None:
        out["executor"] = executor
    out.update({"trials": len(summaries), "simulated_s": round(sim_s, 1), "worker_s": round(cpu_s, 1),
                "real_time_factor_per_worker": round(sim_s / cpu_s, 3) if cpu_s else None})
    if steps:
        out["steps_per_s_per_worker"] = round(sum(s["steps"] for s in summaries.values()) / cpu_s) if cpu_s else None
    return out


def intact_checks(group: dict, *, upright_min: float, speed_tolerance: float) -> dict:
    """The intact trials' checks on their group's statistics: upright share and mean speed vs command."""
    ok = group["speed_ratio_mean"] is not None and abs(group["speed_ratio_mean"] - 1) <= speed_tolerance
    return {"intact_upright": {"value": group["upright_share"], "min": upright_min,
                               "ok": group["upright_share"] >= upright_min},
            "intact_speed": {"value": group["speed_ratio_mean"], "tolerance": speed_tolerance, "ok": bool(ok)}}
