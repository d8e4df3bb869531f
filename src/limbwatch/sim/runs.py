"""What the simulators (the Minitaur's :mod:`limbwatch.sim.engine`, the A1's :mod:`limbwatch.sim.a1.engine`, the
MuJoCo robots' :mod:`limbwatch.sim.mujoco.engine`) share: a trial's timeline on the spec, the gait statistics a run
gathers for the validation, and the dataset driver's parts (running the trials, writing their files as they come,
the ``timing.json``).

The two 12-joint simulators (the A1, the MuJoCo robots) share more: the trial's step plan and its loop (settling,
the fault's step, the gait, the logged rows), a weak motor's ground truth, the sensors' noise and the recorded
topic's artefacts, the gait frequency from the thigh angles, the manifest's columns, the validation's groups and
checks and the dataset's closing files.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.dataset import MANIFEST_COLUMNS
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


# --- the 12-joint simulators (the A1, the MuJoCo robots) -----------------------------------------------------


@dataclass(frozen=True)
class TrialPlan:
    """A trial's physics steps: ``settle`` before step 0 (not logged), ``n_steps`` from it; the gait from
    ``gait_start`` to ``gait_stop``; the fault's step ``fault_step`` (0: a fault of the whole trial; None: intact);
    every ``log_every``-th step a logged row (``n_log`` rows)."""

    settle: int
    n_steps: int
    gait_start: int
    gait_stop: int
    fault_step: int | None
    log_every: int
    n_log: int

    @classmethod
    def of(cls, spec: TrialTimeline, *, dt_s: float, log_every: int, settle_s: float) -> TrialPlan:
        n_steps = int(round(spec.duration_s / dt_s))
        gait_start = int(round(spec.stand_before_s / dt_s))
        fault_step = None
        if spec.has_fault:
            fault_step = gait_start + int(round(float(spec.fault_time_s) / dt_s)) if spec.is_midrun else 0
        return cls(settle=int(round(settle_s / dt_s)), n_steps=n_steps, gait_start=gait_start,
                   gait_stop=gait_start + int(round(spec.gait_s / dt_s)), fault_step=fault_step, log_every=log_every,
                   n_log=n_steps // log_every)


@dataclass(kw_only=True)
class JointRun:
    """What a 12-joint robot's run measured, for its summary and the validation (the robots' runs add their logs):
    upright, forward speed, gait frequency, distance, physics steps, when it fell, a weak motor's ground truth (the
    gait time (s) with the fault on, and the part of it its driver clipped the commanded torque at the weak limit: a
    limit that never clips leaves the logs as an intact motor's; None for the other kinds)."""

    spec: TrialTimeline
    upright: bool
    forward_speed_mps: float
    gait_frequency_hz: float
    distance_m: float
    steps: int
    fell_at_s: float | None = None
    weak_fault_s: float | None = None
    weak_limited_s: float | None = None


class Plant:
    """A simulated robot (``robot``: its ``joint_state()`` and ``body_state()``) as the trial's loop drives it: the
    fault's start, one actuated physics step; ``limit_scale`` (12,), the drivers' limits as a share of nominal (a
    weak motor's drops at its fault)."""

    robot = None
    limit_scale: np.ndarray

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.joint_state()

    def body_state(self):
        return self.robot.body_state()

    def start_fault(self) -> None:
        raise NotImplementedError

    def actuate(self, qd: np.ndarray, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Servo to the targets ``qd`` and step the physics: ``(tau_cmd, x)``, the commanded torques and the
        logged third signal (12,) (the A1's currents, the MuJoCo robots' clipped torques)."""
        raise NotImplementedError

    def clips(self, j: int, tau_cmd: np.ndarray) -> bool:
        """Motor ``j``'s driver clips the command ``tau_cmd[j]`` at its limit."""
        raise NotImplementedError


class WeakTruth:
    """Counts, over the gait, the physics steps with a weak motor's fault on and those at which its driver
    clipped the commanded torque at the weak limit (the only steps at which the motor acts unlike an intact one).
    ``joint``: the weak motor's index (0-11), None when the trial has no weak motor."""

    def __init__(self, joint: int | None, dt_s: float):
        self.joint, self.dt_s = joint, dt_s
        self.on = self.limited = 0

    def observe(self, plant: Plant, tau_cmd: np.ndarray) -> None:
        j = self.joint
        if j is None or plant.limit_scale[j] >= 1.0:
            return
        self.on += 1
        self.limited += int(plant.clips(j, tau_cmd))

    def fields(self) -> dict:
        if self.joint is None:
            return {"weak_fault_s": None, "weak_limited_s": None}
        return {"weak_fault_s": round(self.on * self.dt_s, 3), "weak_limited_s": round(self.limited * self.dt_s, 3)}


def dominant_frequency(x: np.ndarray, rate_hz: float) -> float:
    """The frequency (Hz, 0.5 Hz or more) of the largest peak of ``x``'s Hann-windowed spectrum; 0 if flat or short."""
    x = x - x.mean()
    if x.size < 16 or not np.any(x):
        return 0.0
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    f = np.fft.rfftfreq(x.size, 1.0 / rate_hz)
    spec[f < 0.5] = 0.0
    return float(f[int(np.argmax(spec))])


class TrialLog:
    """What the loop logs: the true ``(q, dq, x)`` of every logged row, ``true`` (n_log, 4 legs, 3 joints, 3), and
    the thigh angles (4,) of the gait's logged rows (for the gait frequency)."""

    def __init__(self, plan: TrialPlan):
        self.plan = plan
        self.true = np.zeros((plan.n_log, 4, 3, 3))
        self.thigh: list[np.ndarray] = []

    def record(self, k: int, in_gait: bool, q: np.ndarray, dq: np.ndarray, x: np.ndarray) -> None:
        p = self.plan
        if k % p.log_every == 0 and k // p.log_every < p.n_log:
            self.true[k // p.log_every] = np.stack([q.reshape(4, 3), dq.reshape(4, 3), x.reshape(4, 3)], axis=-1)
            if in_gait:
                self.thigh.append(q.reshape(4, 3)[:, 1])

    def gait_frequency(self, faulty_leg: int | None, rate_hz: float) -> float:
        """The gait frequency from the signals: the dominant frequency of a healthy leg's thigh angle (median)."""
        healthy = [k for k in range(4) if k != faulty_leg]
        th = np.asarray(self.thigh)
        return float(np.median([dominant_frequency(th[:, k], rate_hz) for k in healthy])) if th.size else 0.0


def run_steps(plan: TrialPlan, plant: Plant, targets: Callable, *, ramp_from: np.ndarray, stand_ramp: int,
              stats: GaitStats, weak: WeakTruth, fault_before_state: bool) -> TrialLog:
    """The trial's loop: settle (easing the targets from ``ramp_from`` into the stance over ``stand_ramp`` steps,
    not logged), then every step: the joint targets ``targets(gait step or None, body state)``, one actuated step,
    the gait statistics, the weak motor's truth, the logged rows. The fault starts at its step before the sensors
    read it (``fault_before_state``) or after."""
    log = TrialLog(plan)
    for k in range(-plan.settle, plan.n_steps):
        if k == plan.fault_step and fault_before_state:
            plant.start_fault()
        q, dq = plant.joint_state()
        b = plant.body_state()
        if k == plan.fault_step and not fault_before_state:
            plant.start_fault()
        in_gait = plan.gait_start <= k < plan.gait_stop
        qd = targets(k - plan.gait_start if in_gait else None, b)
        if k < 0:  # settling: ease into the stance
            qd = ramp_from + (qd - ramp_from) * min(1.0, (k + plan.settle) / max(stand_ramp, 1))
        tau_cmd, x = plant.actuate(qd, q, dq)
        if k < 0:
            continue
        if in_gait:
            weak.observe(plant, tau_cmd)
        stats.observe(k, b, lambda: (x.reshape(4, 3) ** 2).sum(axis=1), 3)
        log.record(k, in_gait, q, dq, x)
    stats.finish(plant.body_state())
    return log


def joint_sensors(true: np.ndarray, rng: np.random.Generator, *, encoder_rad: float, encoder_lsb_rad: float,
                  velocity_rad_s: float, x_offset: float, x_noise: float, x_lsb: float):
    """The sensors' ``(q, dq, x)`` (T, 4, 3) each of the true rows ``true`` (T, 4, 3, 3): encoder noise and
    quantisation, velocity noise, the third signal with a per-motor offset, noise and quantisation."""
    T = true.shape[0]
    q = true[..., 0] + rng.normal(0.0, encoder_rad, (T, 4, 3))
    q = np.round(q / encoder_lsb_rad) * encoder_lsb_rad
    dq = true[..., 1] + rng.normal(0.0, velocity_rad_s, (T, 4, 3))
    offset = rng.normal(0.0, x_offset, (4, 3))
    x = true[..., 2] + offset + rng.normal(0.0, x_noise, (T, 4, 3))
    x = np.round(x / x_lsb) * x_lsb
    return q, dq, x


def topic_artefacts(spec: TrialTimeline, values: np.ndarray, *, rate_hz: float, jitter_ms: float,
                    jitter_clip_ms: float, drop_prob: float) -> tuple[np.ndarray, np.ndarray]:
    """``(time_ms, values)`` of the logged rows ``values`` (T, ...) from ``boot_ms`` at ``rate_hz``; unless the
    spec is ``clean``, as on a recorded topic: time stamps jittered (clipped at ``jitter_clip_ms``, never going
    back) and messages lost (never the first nor the last)."""
    T = values.shape[0]
    t_ms = spec.boot_ms + np.arange(T) * (1000.0 / rate_hz)
    if not spec.clean:
        art = spec.rng(3)
        t_ms = np.maximum.accumulate(t_ms + np.clip(art.normal(0.0, jitter_ms, T), -jitter_clip_ms, jitter_clip_ms))
        keep = art.random(T) >= drop_prob
        keep[0] = keep[-1] = True
        t_ms, values = t_ms[keep], values[keep]
    return t_ms, values


def timed_summary(run, t0: float, dt_s: float) -> dict:
    """A run's summary with its ``wall_s`` (since ``perf_counter()`` read ``t0``) and simulated ``sim_s``."""
    s = run.summary()
    s["wall_s"] = round(time.perf_counter() - t0, 3)
    s["sim_s"] = round(run.steps * dt_s, 3)
    return s


#: ``manifest.csv``'s columns of every simulated 12-joint robot: the Minitaur's, then the fault's kind and joint,
#: the gait, the robot, a weak motor's ``weak_limited_s``, the ``controller`` (``closed``, ``cpg``) and ``engine``.
JOINT_MANIFEST_COLUMNS = (*MANIFEST_COLUMNS, "fault", "fault_joint", "gait", "robot", "weak_limited_s", "controller",
                          "engine")


def joint_manifest_row(relpath: str, spec, summary: dict, *, robot: str, controller: str, engine: str) -> list:
    """A trial's values of :data:`JOINT_MANIFEST_COLUMNS`."""
    s, su = spec, summary
    return [relpath, "N" if s.limb is None else s.limb.name, s.index, f"{s.speed_cmd_mps:.2f}",
            f"{su['distance_m']:.2f}", "fixed", "" if s.fault_time_ms is None else s.fault_time_ms,
            "" if s.fault is None else s.fault.value, s.fault_joint or "", s.gait_name, robot,
            "" if su.get("weak_limited_s") is None else f"{su['weak_limited_s']:.3f}", controller, engine]


def group_stats(items: list[dict]) -> dict:
    """A validation group's trials, upright share, speed ratio (mean, min; upright trials) and gait frequency."""
    up = [s for s in items if s["upright"]]
    ratios = [s["speed_mps"] / s["speed_cmd_mps"] for s in up if s["speed_cmd_mps"] > 0]
    return {"trials": len(items), "upright_share": round(len(up) / len(items), 4),
            "speed_ratio_mean": round(float(np.mean(ratios)), 4) if ratios else None,
            "speed_ratio_min": round(float(np.min(ratios)), 4) if ratios else None,
            "gait_frequency_hz_mean": round(float(np.mean([s["gait_frequency_hz"] for s in up])), 3) if up else None}


def joint_validation(summaries: list[dict], thresholds: dict, *, cpg_faults_apart: bool = False) -> dict:
    """Per group (intact by gait; faults by kind, whole-trial or mid-run, the CPG's apart if
    ``cpg_faults_apart``): upright share, speed ratio, gait Hz; the checks: the closed loop's intact trials upright
    and at the commanded speed, the open-loop CPG's upright and moving forward at ``cpg_min_speed_ratio`` of its
    nominal speed or more (it has no speed loop)."""
    groups: dict[str, list[dict]] = {}
    for s in summaries:
        key = f"N/{s['gait']}" if not s["fault"] else s["fault"] + ("@midrun" if s["midrun"] else "")
        if cpg_faults_apart and s.get("controller") == "cpg" and s["fault"]:
            key += "/cpg"
        groups.setdefault(key, []).append(s)
    per = {k: group_stats(v) for k, v in sorted(groups.items())}
    closed = [s for s in summaries if not s["fault"] and s.get("controller", "closed") == "closed"]
    cpg = [s for s in summaries if not s["fault"] and s.get("controller") == "cpg"]
    checks = {}
    if closed:
        checks.update(intact_checks(group_stats(closed), upright_min=thresholds["intact_upright_share"],
                                    speed_tolerance=thresholds["intact_speed_tolerance"]))
    if cpg:
        g = group_stats(cpg)
        checks["cpg_upright"] = {"value": g["upright_share"], "min": thresholds["intact_upright_share"],
                                 "ok": g["upright_share"] >= thresholds["intact_upright_share"]}
        checks["cpg_forward"] = {"value": g["speed_ratio_min"], "min": thresholds["cpg_min_speed_ratio"],
                                 "ok": g["speed_ratio_min"] is not None
                                 and g["speed_ratio_min"] >= thresholds["cpg_min_speed_ratio"]}
    return {"groups": per, "checks": checks, "ok": all(c["ok"] for c in checks.values()),
            "trials": [{k: v for k, v in s.items() if k != "wall_s"} for s in summaries]}


def format_joint_validation(report: dict) -> str:
    """A short table of :func:`joint_validation`'s report."""
    lines = [f"{'group':<16} {'n':>3} {'upright':>8} {'v/v_cmd':>8} {'gait Hz':>8}"]
    for name, g in report["groups"].items():
        r = "-" if g["speed_ratio_mean"] is None else f"{g['speed_ratio_mean']:.2f}"
        f = "-" if g["gait_frequency_hz_mean"] is None else f"{g['gait_frequency_hz_mean']:.2f}"
        lines.append(f"{name:<16} {g['trials']:>3} {g['upright_share']:>8.2f} {r:>8} {f:>8}")
    for name, c in report["checks"].items():
        lines.append(f"check {name}: {c['value']} -> {'ok' if c['ok'] else 'FAIL'}")
    return "\n".join(lines)


def finish_joint_dataset(out: Path, specs: list, summaries: dict[int, dict], wall_s: float, *, jobs: int,
                         manifest: list[list], validation: Callable[[list[dict]], dict], meta: dict) -> Path:
    """A 12-joint dataset's closing files, once its trials are written: ``manifest.csv`` (``manifest``: the header,
    then a row per trial), ``validation.json`` (``validation`` of the summaries in file order, with ``meta``),
    ``timing.json``."""
    write_csv(out / "manifest.csv", manifest)
    report = validation([summaries[s.index] for s in specs])
    report.update(meta)
    write_json(out / "validation.json", report, sort_keys=True)
    write_json(out / "timing.json", timing_report(summaries, wall_s=wall_s, jobs=jobs))
    return out
