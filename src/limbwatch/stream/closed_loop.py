"""Closed loop in the simulator: the monitor, fed the robot's own 60 Hz record, switches its gait.

A mid-run fault trial runs in the simulator (:func:`limbwatch.sim.run_trial`) with a
per-tick callback: each 60 Hz record goes, as a :class:`~limbwatch.verdict.Tick`, to
:meth:`Monitor.update_one <limbwatch.stream.Monitor.update_one>`; on a verdict event,
:class:`GaitSwitcher` (the controller interface) maps the verdict to its recovery gait
(:func:`limbwatch.verdict.recovery_gait`) and, for a tripod gait, switches the
controller to tripedal pronking without that limb
(:meth:`limbwatch.sim.TrialControl.set_tripedal`).

Each trial runs in three modes on the same spec (same seed, same fault): ``switch``
(the monitor decides), ``none`` (the monitor watches, the controller keeps the
quadrupedal pronk) and ``oracle`` (the controller switches at the fault's own tick: the
best any detector could do). Reported per trial: the detection delay (fault onset to
the first verdict naming the lost limb; in ms and in 60 Hz samples), whether the
robot stayed upright, and the distance travelled from the fault to the end of the gait.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError
from limbwatch.limbs import DISPLAY_ORDER, Limb
from limbwatch.stream.clock import ManualClock
from limbwatch.stream.monitor import Event, Monitor
from limbwatch.verdict import Gait, StreamScorer, Tick, Verdict, recovery_gait

MODES = ("switch", "none", "oracle")
SAMPLE_MS = 1000.0 / 60.0


class GaitSwitcher:
    """The controller interface: verdicts in, gait changes out.

    :meth:`observe` takes the verdict at every tick. A verdict whose recovery gait is a
    tripod switches the controller to the tripedal pronk without that limb once it has
    held for ``hold_ms`` of controller time (0: at once); again if a later verdict names
    another limb. ``pronk`` and ``stand`` change nothing once switched: a lost leg does not
    grow back, and the simulated controller has no stand command mid-gait.
    """

    def __init__(self, control, *, hold_ms: float = 0.0):
        self.control = control
        self.hold_ms = float(hold_ms)
        self.gait = Gait.PRONK
        self._candidate: Gait | None = None
        self._since_ms = 0.0
        self.log: list[tuple[float, Gait]] = []  # (time_ms, gait switched to)

    def observe(self, verdict: Verdict | None, time_ms: float) -> bool:
        """The verdict now; True when the gait was switched at this tick."""
        gait = recovery_gait(verdict) if verdict is not None else None
        if gait is None or gait.missing_limb is None:
            self._candidate = None
            return False
        if gait is not self._candidate:
            self._candidate, self._since_ms = gait, float(time_ms)
        if gait is self.gait or time_ms - self._since_ms < self.hold_ms:
            return False
        self.control.set_tripedal(gait.missing_limb)
        self.gait = gait
        self.log.append((float(time_ms), gait))
        return True


@dataclass
class ClosedLoopResult:
    """One trial in one mode."""

    trial: int
    seed: int
    limb: str
    mode: str
    fault_time_ms: float
    detected_ms: float | None  # first verdict naming the lost limb, at or after the fault
    delay_ms: float | None
    delay_samples: float | None
    false_alarm_ms: float | None  # first verdict other than N before the fault
    wrong_first: str | None  # the first non-N verdict after the fault, if it is not the lost limb
    switched_ms: float | None  # when the gait was first switched (oracle: at the fault)
    switched_to: str | None
    switches: int  # how many times the gait was switched
    hold_ms: float  # the switch waited for the verdict to hold this long
    upright: bool
    fell_at_s: float | None
    distance_after_fault_m: float | None
    distance_gait_m: float
    events: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def _run_one(spec, scorer: StreamScorer, mode: str, *, hold_ms: float = 0.0) -> ClosedLoopResult:
    from limbwatch.sim import run_trial

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    monitor = Monitor(scorer, clock=ManualClock())
    fault_ms = float(spec.fault_time_ms)
    lost = spec.lost_limb
    state: dict = {"switcher": None, "events": [], "pos_fault": None, "pos_last": None, "oracle_done": False}

    def on_tick(tick: Tick, control) -> None:
        if state["switcher"] is None:
            state["switcher"] = GaitSwitcher(control, hold_ms=hold_ms if mode == "switch" else 0.0)
        pos = getattr(control, "body_position_m", None)
        if pos is not None:
            state["pos_last"] = np.array(pos, dtype=float)
            if state["pos_fault"] is None and tick.time_ms >= fault_ms:
                state["pos_fault"] = state["pos_last"].copy()
        if mode == "oracle" and not state["oracle_done"] and tick.time_ms >= fault_ms:
            state["oracle_done"] = True
            state["switcher"].observe(Verdict.of(lost), tick.time_ms)
        monitor.update_one(tick)
        state["events"].extend(monitor.last_events)
        if mode == "switch":
            state["switcher"].observe(monitor.verdict_, float(tick.time_ms))

    run = run_trial(spec, on_tick=on_tick)
    events: list[Event] = state["events"]
    verdicts = [e for e in events if e.verdict is not None]
    detected = next((e.time_ms for e in verdicts if e.time_ms >= fault_ms and e.verdict.limb is lost), None)
    false_alarm = next((e.time_ms for e in verdicts if e.time_ms < fault_ms and e.verdict is not Verdict.N), None)
    first_after = next((e for e in verdicts if e.time_ms >= fault_ms and e.verdict is not Verdict.N), None)
    sw = state["switcher"]
    applied = list(sw.log) if sw else []
    dist_after = None
    if state["pos_fault"] is not None:
        end = getattr(run, "end_position_m", None)
        end = np.asarray(end, dtype=float) if end is not None else state["pos_last"]
        dist_after = float(np.hypot(*(end[:2] - state["pos_fault"][:2])))
    delay = None if detected is None else float(detected - fault_ms)
    return ClosedLoopResult(
        trial=int(spec.index), seed=int(spec.seed), limb=lost.name, mode=mode, fault_time_ms=fault_ms, detected_ms=detected,
        delay_ms=delay, delay_samples=None if delay is None else delay / SAMPLE_MS,
        false_alarm_ms=false_alarm,
        wrong_first=(first_after.verdict.value if first_after is not None and first_after.verdict.limb is not lost
                     else None),
        switched_ms=applied[0][0] if applied else None, switched_to=applied[0][1].value if applied else None,
        switches=len(applied), hold_ms=float(hold_ms) if mode == "switch" else 0.0,
        upright=bool(run.upright), fell_at_s=run.fell_at_s, distance_after_fault_m=dist_after,
        distance_gait_m=float(run.distance_m), events=[e.to_json() for e in events])


def _worker(args) -> list[dict]:
    model, spec, modes, hold_ms, uncalibrated = args
    from limbwatch.diagnose import load_diagnoser

    out = []
    for mode in modes:
        scorer = load_diagnoser(Path(model), uncalibrated=uncalibrated)
        out.append(_run_one(spec, scorer, mode, hold_ms=hold_ms).to_dict())
    return out


def closed_loop_specs(preset: str = "quick", *, seed: int = 1, limbs: Iterable[Limb] | None = None,
                      per_limb: int | None = None) -> list:
    """The mid-run fault trials of a simulator preset (no serial artefacts: the robot's own record)."""
    from limbwatch.sim import preset_specs

    want = set(limbs) if limbs is not None else set(Limb)
    specs = [s for s in preset_specs(preset, seed=seed, clean=True) if s.is_midrun and s.lost_limb in want]
    if per_limb is not None:
        kept, seen = [], {}
        for s in specs:
            if seen.get(s.lost_limb, 0) < per_limb:
                kept.append(s)
                seen[s.lost_limb] = seen.get(s.lost_limb, 0) + 1
        specs = kept
    if not specs:
        raise InputError(f"preset {preset!r} has no mid-run fault trials for {sorted(lb.name for lb in want)}")
    return specs


def run_closed_loop(model: str | Path, specs: Sequence, *, modes: Sequence[str] = MODES, jobs: int = 1,
                    hold_ms: float = 0.0, progress=None, uncalibrated: bool = False) -> list[dict]:
    """Every spec in every mode; one process per trial when ``jobs > 1``. Results in spec order.
    The model's Diagnoser is loaded (and checked) once here first, so a bad model fails before any run."""
    from limbwatch.diagnose import load_diagnoser

    model = Path(model)
    load_diagnoser(model, uncalibrated=uncalibrated)
    tasks = [(str(model), s, tuple(modes), float(hold_ms), bool(uncalibrated)) for s in specs]
    results: list[dict] = []
    if jobs <= 1:
        for t in tasks:
            r = _worker(t)
            results.extend(r)
            if progress:
                progress(r)
        return results
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        for r in ex.map(_worker, tasks):
            results.extend(r)
            if progress:
                progress(r)
    return results


def _f(v, fmt="{:.0f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def render_table(results: Sequence[dict]) -> str:
    """Per lost limb: detection delay, upright and distance after the fault, per mode."""
    by = {}
    for r in results:
        by.setdefault((r["limb"], r.get("seed", 0), r["trial"]), {})[r["mode"]] = r
    modes = [m for m in MODES if any(m in v for v in by.values())]
    head = ["limb", "seed:trial", "delay ms (samples)", "switches"]
    for m in modes:
        head += [f"upright [{m}]", f"m after fault [{m}]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = {lb.name: i for i, lb in enumerate(DISPLAY_ORDER)}
    for (limb, seed, trial), rs in sorted(by.items(), key=lambda kv: (order[kv[0][0]], kv[0][1], kv[0][2])):
        ref = rs.get("switch") or next(iter(rs.values()))
        delay = ("missed" if ref["delay_ms"] is None else
                 f"{ref['delay_ms']:.0f} ({ref['delay_samples']:.1f})")
        if ref.get("wrong_first"):
            delay += f", first said {ref['wrong_first']}"
        if ref.get("false_alarm_ms") is not None:
            delay += ", false alarm before the fault"
        sw = rs.get("switch")
        row = [limb, f"{seed}:{trial}", delay, "-" if sw is None else str(sw.get("switches", "-"))]
        for m in modes:
            r = rs.get(m)
            row += ["-" if r is None else ("yes" if r["upright"] else f"no ({_f(r['fell_at_s'], '{:.1f}')} s)"),
                    "-" if r is None else _f(r["distance_after_fault_m"], "{:.2f}")]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def summary(results: Sequence[dict]) -> dict:
    sw = [r for r in results if r["mode"] == "switch"]
    d = np.array([r["delay_samples"] for r in sw if r["delay_samples"] is not None], dtype=float)
    out = {"trials": len(sw), "detected": int(d.size),
           "delay_samples_median": float(np.median(d)) if d.size else None,
           "delay_samples_p95": float(np.percentile(d, 95)) if d.size else None,
           "false_alarms": sum(r["false_alarm_ms"] is not None for r in sw)}
    for m in MODES:
        rs = [r for r in results if r["mode"] == m]
        if rs:
            out[f"upright_{m}"] = f"{sum(r['upright'] for r in rs)}/{len(rs)}"
    return out


def parse_limbs(text: str | None) -> list[Limb] | None:
    if not text:
        return None
    return [Limb.parse(x) for x in text.split(",") if x.strip()]


def add_arguments(p) -> None:
    """The options of ``limbwatch simulate --closed-loop MODEL`` (besides ``--preset``, ``--seed``, ``--jobs``)."""
    p.add_argument("--closed-loop", metavar="MODEL", default=None,
                   help="closed loop: run the preset's mid-run fault trials with MODEL's monitor fed the robot's "
                        "own 60 Hz record; on a lost-limb verdict the robot switches to the tripedal gait. "
                        "Prints per lost limb: detection delay, upright, distance after the fault, with the "
                        "switch, without it, and with an oracle switch at the fault")
    p.add_argument("--limbs", default=None, metavar="LF,RF,...", help="with --closed-loop: only these lost limbs")
    p.add_argument("--per-limb", type=int, default=None, metavar="K",
                   help="with --closed-loop: at most K trials per lost limb")
    p.add_argument("--modes", default=",".join(MODES), metavar="M,...",
                   help=f"with --closed-loop: which of {','.join(MODES)} to run (default all)")
    p.add_argument("--switch-hold-ms", type=float, default=0.0, metavar="MS",
                   help="with --closed-loop: switch once the lost-limb verdict has held for MS ms (default 0)")
    p.add_argument("--closed-loop-json", metavar="OUT", default=None,
                   help="with --closed-loop: write every result (and its events) as JSON")
    p.add_argument("--uncalibrated", action="store_true",
                   help="with --closed-loop: use the uncalibrated default Diagnoser instead of the model's "
                        "diagnoser.json (said in the output)")


def run_from_args(args) -> int:
    """``limbwatch simulate --closed-loop MODEL``: run, print the table, optionally write JSON."""
    import json
    import sys

    from limbwatch.fsutil import atomic_write_text

    model = Path(args.closed_loop)
    if not model.is_dir():
        raise InputError("no such model folder", path=model)
    specs = closed_loop_specs(getattr(args, "preset", "quick") or "quick", seed=int(getattr(args, "seed", 1)),
                              limbs=parse_limbs(args.limbs), per_limb=args.per_limb)

    def progress(rs):
        for r in rs:
            print(f"closed loop: trial {r['trial']} lost {r['limb']} [{r['mode']}]: delay "
                  f"{_f(r['delay_ms'])} ms, upright {r['upright']}, {_f(r['distance_after_fault_m'], '{:.2f}')} m "
                  "after the fault", file=sys.stderr, flush=True)

    modes = [m.strip() for m in (getattr(args, "modes", None) or ",".join(MODES)).split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise InputError(f"--modes: unknown mode(s) {bad}; choose from {list(MODES)}")
    print(f"closed loop: {len(specs)} mid-run fault trial(s) of preset {getattr(args, 'preset', 'quick')!r}, "
          f"seed {getattr(args, 'seed', 1)} (use a seed the model was not trained on), modes {modes}",
          file=sys.stderr, flush=True)
    uncalibrated = bool(getattr(args, "uncalibrated", False))
    if uncalibrated:
        from limbwatch.diagnose.cli import UNCALIBRATED_NOTE

        print(f"closed loop: {UNCALIBRATED_NOTE}", file=sys.stderr, flush=True)
    results = run_closed_loop(model, specs, modes=modes, jobs=int(getattr(args, "jobs", 1) or 1),
                              hold_ms=float(getattr(args, "switch_hold_ms", 0.0) or 0.0), progress=progress,
                              uncalibrated=uncalibrated)
    if uncalibrated:
        print(UNCALIBRATED_NOTE)
    print(render_table(results))
    print(json.dumps(summary(results)))
    if args.closed_loop_json:
        atomic_write_text(args.closed_loop_json, json.dumps(results, indent=1) + "\n")
    return 0


__all__ = ["ClosedLoopResult", "GaitSwitcher", "MODES", "closed_loop_specs", "render_table", "run_closed_loop",
           "summary", "add_arguments", "run_from_args"]
