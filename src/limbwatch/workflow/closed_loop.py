"""Closed loop in the simulator: the monitor, fed the robot's own 60 Hz record, switches its gait.

A mid-run fault trial runs in the simulator (:func:`limbwatch.sim.run_trial`) with a
per-tick callback: each 60 Hz record goes, as a :class:`~limbwatch.verdict.Tick`, to
:meth:`Monitor.update_one <limbwatch.stream.Monitor.update_one>`; at every tick
:class:`GaitSwitcher` (the controller interface) takes the verdict and acts by its
:class:`SwitchPolicy`, a staged response: at the first alarm a slower pronk
(:meth:`limbwatch.sim.TrialControl.set_speed_scale`; no isolation needed, no leg folded),
then, once the verdict has held with confidence and the named leg's own motor current
agrees (a lost leg carries no load), the tripedal pronk without that limb
(:meth:`limbwatch.sim.TrialControl.set_tripedal`), then an isolation lock (another limb
only on overwhelming, sustained evidence). ``SwitchPolicy.legacy()`` is the switcher
before (switch at once on every new limb verdict). The switch count is reported.

Each trial runs in three modes on the same spec (same seed, same fault): ``switch``
(the monitor decides), ``none`` (the monitor watches, the controller keeps the
quadrupedal pronk) and ``oracle`` (the controller switches at the fault's own tick: the
best any detector could do). Reported per trial: the detection delay (fault onset to
the first verdict naming the lost limb; in ms and in 60 Hz samples), whether the
robot stayed upright, and the distance travelled from the fault to the end of the gait.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError
from limbwatch.limbs import DISPLAY_ORDER, Limb
from limbwatch.stream.clock import ManualClock
from limbwatch.stream.monitor import Event, Monitor
from limbwatch.trial import LOG_V1_CHANNELS
from limbwatch.verdict import Gait, StreamScorer, Tick, Verdict, recovery_gait
from limbwatch.workflow.defaults import UNCALIBRATED_NOTE

MODES = ("switch", "none", "oracle")
SAMPLE_MS = 1000.0 / 60.0


@dataclass(frozen=True)
class SwitchPolicy:
    """When :class:`GaitSwitcher` acts on the monitor's verdicts (times in controller ms).

    The staged response:

    1. **Caution** (no isolation needed): at the first verdict other than ``N`` (an alarm,
       limb known or not), the forward speed command is scaled by ``caution_speed_scale``
       (``None``: nothing). A slower pronk needs smaller touchdown angles and less thrust;
       it suits any one lost leg and folds none.
    2. **Isolation**: the tripod gait without limb X (which folds X into its stump pose) once
       the verdict has named X for ``hold_ms`` with confidence >= ``min_confidence`` and X's
       *own* signals agree (:meth:`GaitSwitcher.own_signals_agree`): over the last
       ``own_window_ticks`` ticks X's motor current, relative to its own in the
       ``own_baseline_ticks`` before, fell to at most ``own_current_ratio`` times the other
       limbs' median, and X stays extended beyond the others by ``own_extension_m`` or more,
       more than any other leg (a lost leg carries no load and meets no ground; a working leg
       wrongly named carries its share, and the diagonal partner a loss unloads still touches
       down). ``own_current_ratio=None``: no such check.
    3. **Isolation lock**: once switched for X, a switch to another limb Y needs the
       evidence for Y to be overwhelming: the isolation posterior of Y above X's by at
       least ``reswitch_margin`` on every tick for ``reswitch_ms``, the verdict naming Y, and
       Y's own signals agreeing. (``reswitch_margin`` 0 and ``reswitch_ms`` 0: any new
       verdict switches, the behaviour before the lock.)

    :meth:`legacy` is the switcher before issue 14 (switch at once, again on every new limb).
    The hold, the confidence, the lock and the caution step were chosen on closed-loop runs of
    the quick preset's seeds 0, 2 and 3 (issue 14's first change): a 100 ms hold cost upright
    trials (8/12 against 10/12 without); halving the speed at the first alarm changed no trial's
    outcome, so it is off by default (``caution_speed_scale=0.5`` turns it on). The own-signal
    check (8-tick window, 60-tick baseline, 2 cm) was built from the physics of quick seed 1's
    losses and checked once on ``paper`` seed 2, never on a reported seed (docs/monitor.md).
    """

    hold_ms: float = 0.0
    min_confidence: float = 0.5
    own_current_ratio: float | None = 0.6
    own_window_ticks: int = 8
    own_baseline_ticks: int = 60
    own_extension_m: float | None = 0.02
    caution_speed_scale: float | None = None
    reswitch_margin: float = 0.8
    reswitch_ms: float = 1000.0

    def __post_init__(self) -> None:
        if self.hold_ms < 0 or self.reswitch_ms < 0 or self.reswitch_margin < 0:
            raise ValueError("hold_ms, reswitch_ms and reswitch_margin must be >= 0")
        if not 0 <= self.min_confidence <= 1:
            raise ValueError("min_confidence must be in [0, 1]")
        if self.own_window_ticks < 1 or self.own_baseline_ticks < 1:
            raise ValueError("own_window_ticks and own_baseline_ticks must be >= 1")
        if self.caution_speed_scale is not None and not 0 < self.caution_speed_scale <= 1:
            raise ValueError("caution_speed_scale must be in (0, 1]")
        if self.own_current_ratio is not None and not self.own_current_ratio > 0:
            raise ValueError("own_current_ratio must be > 0")

    @classmethod
    def legacy(cls, hold_ms: float = 0.0) -> SwitchPolicy:
        return cls(hold_ms=hold_ms, min_confidence=0.0, own_current_ratio=None, caution_speed_scale=None,
                   reswitch_margin=0.0, reswitch_ms=0.0)


_CUR = [c.name for c in LOG_V1_CHANNELS].index("current_alpha_A"), [c.name for c in LOG_V1_CHANNELS].index(
    "current_beta_A")
_EXT = [c.name for c in LOG_V1_CHANNELS].index("position_m")


class GaitSwitcher:
    """The controller interface: verdicts in, gait changes out (the staged response of :class:`SwitchPolicy`).

    :meth:`observe` takes the verdict at every tick (with its confidence, the isolation
    posteriors and the tick itself when the caller has them). ``pronk`` and ``stand`` change
    nothing once switched: a lost leg does not grow back, and the simulated controller has no
    stand command mid-gait. ``log`` holds the tripod switches, ``caution_ms`` the time of the
    caution step (None: not taken).
    """

    def __init__(self, control, *, hold_ms: float | None = None, policy: SwitchPolicy | None = None):
        if policy is None:
            policy = SwitchPolicy.legacy(hold_ms or 0.0) if hold_ms is not None else SwitchPolicy()
        elif hold_ms is not None:
            policy = dataclasses.replace(policy, hold_ms=float(hold_ms))
        self.control = control
        self.policy = policy
        self.hold_ms = float(policy.hold_ms)
        self.gait = Gait.PRONK
        self._candidate: Gait | None = None
        self._since_ms = 0.0
        self._over: Limb | None = None  # the limb whose evidence beats the current one's (isolation lock)
        self._over_since_ms = 0.0
        self.caution_ms: float | None = None
        self.log: list[tuple[float, Gait]] = []  # (time_ms, gait switched to)
        self.spare: Limb | None = None  # the leg the spare gait relieves (a weak motor), if taken
        self.spare_log: list[tuple[float, Gait]] = []  # (time_ms, spare gait switched to)
        self.blocked: dict[str, int] = {}  # ticks a tripod verdict did not switch, by reason
        W = policy.own_window_ticks + policy.own_baseline_ticks
        self._cur2 = np.zeros((W, 4))  # per tick, alpha^2 + beta^2 of each limb (NaN: no record)
        self._ext = np.zeros((W, 4))  # per tick, each limb's extension (m; NaN: no record)
        self._cur_pos = 0
        self._cur_n = 0

    @property
    def switches(self) -> int:
        return len(self.log)

    def _record(self, tick: Tick | None) -> None:
        if tick is None:
            return
        row = np.full(4, np.nan)
        ext = np.full(4, np.nan)
        v = np.asarray(tick.values, dtype=np.float64)
        for j, lb in enumerate(tick.limbs):
            if tick.present[j]:
                row[lb.code] = v[j, _CUR[0]] ** 2 + v[j, _CUR[1]] ** 2
                ext[lb.code] = v[j, _EXT]
        self._cur2[self._cur_pos] = row
        self._ext[self._cur_pos] = ext
        self._cur_pos = (self._cur_pos + 1) % len(self._cur2)
        self._cur_n = min(self._cur_n + 1, len(self._cur2))

    def own_signals_agree(self, limb: Limb) -> bool:
        """``limb``'s own signals say it is lost. Its current fell: its RMS current over the last
        ``own_window_ticks``, over its own RMS in the ``own_baseline_ticks`` before them, is at most
        ``own_current_ratio`` x the median of the other limbs' same ratio. And it meets no ground: over the
        same window its mean extension beyond the median of the others' is at least ``own_extension_m`` and
        the largest of the four (``None``: not checked). Each leg is its own reference (the back legs of a pronk draw less current than the front
        ones at some phases of the hop), and the other legs' ratios cancel what every leg shares (the phase of
        the hop a short window falls on, a change of speed)."""
        ratio = self.policy.own_current_ratio
        if ratio is None:
            return True
        N = len(self._cur2)
        if self._cur_n < N:
            return False  # not a full window yet: no evidence of the leg's own
        W = self.policy.own_window_ticks
        order = (self._cur_pos - 1 - np.arange(N)) % N  # most recent first
        ring = self._cur2[order]
        with np.errstate(invalid="ignore", divide="ignore"):
            rec = np.sqrt(np.nanmean(ring[:W], axis=0))
            base = np.sqrt(np.nanmean(ring[W:], axis=0))
            rel = rec / base
        if not np.isfinite(rel[limb.code]):
            return False
        others = [rel[j] for j in range(4) if j != limb.code and np.isfinite(rel[j])]
        if not others:
            return False
        if not rel[limb.code] <= ratio * float(np.median(others)):
            return False
        ext_m = self.policy.own_extension_m
        if ext_m is None:
            return True
        # losing a leg unloads its diagonal partner too (the body rolls onto the other diagonal), but only
        # the lost leg, meeting no ground, stays extended beyond the others
        e = self._ext[order[:W]]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            excess = np.array([np.nanmean(e[:, j] - np.nanmedian(np.delete(e, j, axis=1), axis=1))
                               for j in range(4)])
        x = excess[limb.code]
        rest = [excess[j] for j in range(4) if j != limb.code and np.isfinite(excess[j])]
        return bool(np.isfinite(x) and x >= ext_m and all(x > r for r in rest))

    def _spare(self, gait: Gait, t: float, confidence: float | None) -> bool:
        """The spare gait for a weak motor's leg (only from the quadrupedal pronk: a tripod stays)."""
        if gait is not self._candidate:
            self._candidate, self._since_ms = gait, t
        if self.gait is not Gait.PRONK or self.spare is gait.spared_limb or not hasattr(self.control, "set_spare"):
            return False
        if t - self._since_ms < self.policy.hold_ms:
            return self._block("hold")
        if confidence is not None and confidence < self.policy.min_confidence:
            return self._block("confidence")
        self.control.set_spare(gait.spared_limb)
        self.spare = gait.spared_limb
        self.spare_log.append((t, gait))
        return False

    def _block(self, why: str) -> bool:
        self.blocked[why] = self.blocked.get(why, 0) + 1
        return False

    def observe(self, verdict: Verdict | None, time_ms: float, *, confidence: float | None = None,
                posteriors: np.ndarray | None = None, tick: Tick | None = None, fault=None) -> bool:
        """The verdict now (and the kind of its fault, None: ``lost``); True when the gait was switched to a
        tripod at this tick. A weak motor's verdict asks for the spare gait instead
        (:meth:`limbwatch.sim.TrialControl.set_spare`: the leg keeps walking with less load), taken once the
        verdict holds with confidence; it folds no leg, so it needs no own-signal check."""
        pol = self.policy
        t = float(time_ms)
        self._record(tick)
        if verdict is None:
            self._candidate = None
            return False
        if verdict is not Verdict.N and self.caution_ms is None and pol.caution_speed_scale is not None \
                and hasattr(self.control, "set_speed_scale"):
            self.control.set_speed_scale(pol.caution_speed_scale)
            self.caution_ms = t
        gait = recovery_gait(verdict, fault)
        if gait.spared_limb is not None:
            return self._spare(gait, t, confidence)
        limb = gait.missing_limb
        if limb is None:
            self._candidate = None
            self._over = None
            return False
        if gait is not self._candidate:
            self._candidate, self._since_ms = gait, t
        if gait is self.gait:
            self._over = None
            return False
        if self.gait is not Gait.PRONK and (pol.reswitch_margin > 0 or pol.reswitch_ms > 0):
            # the isolation lock: another limb only on overwhelming, sustained evidence
            cur = self.gait.missing_limb
            if posteriors is None:
                return self._block("lock")
            p = np.asarray(posteriors, dtype=np.float64)
            if not p[limb.code] - p[cur.code] >= pol.reswitch_margin:
                self._over = None
                return self._block("lock")
            if self._over is not limb:
                self._over, self._over_since_ms = limb, t
            if t - self._over_since_ms < pol.reswitch_ms:
                return self._block("lock")
        if t - self._since_ms < pol.hold_ms:
            return self._block("hold")
        if confidence is not None and confidence < pol.min_confidence:
            return self._block("confidence")
        if not self.own_signals_agree(limb):
            return self._block("own_signals")
        self.control.set_tripedal(limb)
        self.gait = gait
        self._over = None
        self.log.append((t, gait))
        return True


@dataclass
class ClosedLoopResult:
    """One trial in one mode."""

    trial: int
    seed: int
    limb: str  # the lost limb; "N" for an intact trial
    mode: str
    fault_time_ms: float | None  # None: an intact trial
    detected_ms: float | None  # first verdict naming the lost limb, at or after the fault
    delay_ms: float | None
    delay_samples: float | None
    false_alarm_ms: float | None  # first verdict other than N before the fault
    wrong_first: str | None  # the first non-N verdict after the fault, if it is not the lost limb
    switched_ms: float | None  # when the gait was first switched (oracle: at the fault)
    switched_to: str | None
    switches: int  # how many times the gait was switched to a tripod
    hold_ms: float  # the switch waited for the verdict to hold this long
    caution_ms: float | None = None  # when the caution step (slower pronk) was taken, if it was
    upright: bool = True
    fell_at_s: float | None = None
    distance_after_fault_m: float | None = None
    distance_gait_m: float = 0.0
    blocked: dict = field(default_factory=dict)  # tripod verdicts that did not switch, ticks by reason
    switch_log: list = field(default_factory=list)  # every tripod switch: [time_ms, gait]
    events: list[dict] = field(default_factory=list)
    gait_s: float = 0.0  # the trial's gait duration (s): hours of pronking for the false switches per hour
    spare_log: list = field(default_factory=list)  # spare-gait switches (a weak motor): [time_ms, gait]

    def to_dict(self) -> dict:
        return asdict(self)


def _run_one(spec, scorer: StreamScorer, mode: str, *, hold_ms: float | None = None,
             policy: SwitchPolicy | None = None, tell_gait: bool = True) -> ClosedLoopResult:
    from limbwatch.sim import run_trial  # the simulator loads on first use (PyBullet)

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    monitor = Monitor(scorer, clock=ManualClock())
    # The controller tells the monitor its gait: standing until its plan starts the gait, the pronk (or the
    # tripod it switched to) while the gait runs, standing again from the stop it commands (the landing
    # that follows is no gait the loss signature has levels for).
    gait_on_ms = spec.boot_ms + 1000.0 * spec.stand_before_s
    gait_off_ms = gait_on_ms + 1000.0 * spec.gait_s
    lost = spec.lost_limb
    # an intact trial (the false switches of intact pronking): no fault, every alarm a false one
    fault_ms = float(spec.fault_time_ms) if lost is not None and spec.is_midrun else math.inf
    state: dict = {"switcher": None, "events": [], "pos_fault": None, "pos_last": None, "oracle_done": False}

    def on_tick(tick: Tick, control) -> None:
        if state["switcher"] is None:
            # the oracle switches at the fault's own tick (nothing to wait for); the monitor's switch
            # follows the policy
            state["switcher"] = (GaitSwitcher(control, hold_ms=hold_ms, policy=policy) if mode == "switch"
                                 else GaitSwitcher(control, policy=SwitchPolicy.legacy()))
        pos = getattr(control, "body_position_m", None)
        if pos is not None:
            state["pos_last"] = np.array(pos, dtype=float)
            if state["pos_fault"] is None and tick.time_ms >= fault_ms:
                state["pos_fault"] = state["pos_last"].copy()
        if mode == "oracle" and lost is not None and not state["oracle_done"] and tick.time_ms >= fault_ms:
            state["oracle_done"] = True
            state["switcher"].observe(Verdict.of(lost), tick.time_ms)
        if tell_gait:
            running = Gait.STAND if not gait_on_ms <= tick.time_ms < gait_off_ms else state["switcher"].gait
            if running is not monitor.gait_:
                monitor.set_gait(running)
        monitor.update_one(tick)
        state["events"].extend(monitor.last_events)
        if mode == "switch":
            a = monitor.assessment_
            post = scorer.posteriors() if hasattr(scorer, "posteriors") else None
            sw = state["switcher"]
            # a switch reaches the monitor at the next tick, before its update (the gait check above)
            sw.observe(monitor.verdict_, float(tick.time_ms), confidence=None if a is None else float(a.confidence),
                       posteriors=post, tick=tick, fault=monitor.fault_)

    run = run_trial(spec, on_tick=on_tick)
    events: list[Event] = state["events"]
    verdicts = [e for e in events if e.verdict is not None]
    detected = None if lost is None else next(
        (e.time_ms for e in verdicts if e.time_ms >= fault_ms and e.verdict.limb is lost), None)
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
        trial=int(spec.index), seed=int(spec.seed), limb="N" if lost is None else lost.name, mode=mode,
        fault_time_ms=fault_ms if math.isfinite(fault_ms) else None, detected_ms=detected,
        delay_ms=delay, delay_samples=None if delay is None else delay / SAMPLE_MS,
        false_alarm_ms=false_alarm,
        wrong_first=(first_after.verdict.value if first_after is not None and first_after.verdict.limb is not lost
                     else None), gait_s=float(spec.gait_s),
        switched_ms=applied[0][0] if applied else None, switched_to=applied[0][1].value if applied else None,
        switches=len(applied), hold_ms=float(sw.hold_ms) if sw else 0.0,
        caution_ms=sw.caution_ms if sw else None, blocked=dict(sw.blocked) if sw else {},
        switch_log=[[t, g.value] for t, g in applied],
        spare_log=[[t, g.value] for t, g in sw.spare_log] if sw else [],
        upright=bool(run.upright), fell_at_s=run.fell_at_s, distance_after_fault_m=dist_after,
        distance_gait_m=float(run.distance_m), events=[e.to_json() for e in events])


def _worker(args) -> list[dict]:
    from limbwatch.workflow.model import Model

    model, spec, modes, policy, uncalibrated, tell_gait = args
    out = []
    for mode in modes:
        scorer = Model.load(Path(model), uncalibrated=uncalibrated).diagnoser
        out.append(_run_one(spec, scorer, mode, policy=policy, tell_gait=tell_gait).to_dict())
    return out


def closed_loop_specs(preset: str = "quick", *, seed: int = 1, limbs: Iterable[Limb] | None = None,
                      per_limb: int | None = None, intact: bool = False) -> list:
    """The mid-run lost-limb trials of a simulator preset (no serial artefacts: the robot's own record);
    ``intact``: its intact trials instead (the false switches of intact pronking)."""
    from limbwatch.sim import preset_specs

    if intact:
        specs = [s for s in preset_specs(preset, seed=seed, clean=True) if not s.has_fault]
        if not specs:
            raise InputError(f"preset {preset!r} has no intact trials")
        return specs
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
                    policy: SwitchPolicy | None = None, progress=None, uncalibrated: bool = False,
                    tell_gait: bool = True) -> list[dict]:
    """Every spec in every mode; one process per trial when ``jobs > 1``. Results in spec order.
    ``tell_gait`` False: the monitor is not told the controller's gait (no loss signature, no tripod levels:
    the monitor before issue 14).
    The model's Diagnoser is loaded (and checked) once here first, so a bad model fails before any run."""
    from limbwatch.workflow.model import Model

    model = Path(model)
    Model.load(model, uncalibrated=uncalibrated)
    policy = policy if policy is not None else SwitchPolicy()
    tasks = [(str(model), s, tuple(modes), policy, bool(uncalibrated), bool(tell_gait)) for s in specs]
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


def _pct(v: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(v, dtype=float), q)) if len(v) else None


def render_per_limb(results: Sequence[dict]) -> str:
    """:func:`per_limb_table` as Markdown."""
    head, rows = per_limb_table(results)
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
                      *("| " + " | ".join(r) + " |" for r in rows)])


def per_limb_table(results: Sequence[dict]) -> tuple[list[str], list[list[str]]]:
    """(header, rows), one row per lost limb: upright after the fault (switch / none / oracle), detection delay
    (60 Hz samples: median, p95, detected), tripod switches (total, max per trial), wrong switches (the trials
    in which a tripod folded a working leg), median distance after the fault per mode; a last row over all."""
    faults = [r for r in results if r["limb"] != "N"]
    modes = [m for m in MODES if any(r["mode"] == m for r in faults)]
    head = ["lost limb", "trials", *[f"upright [{m}]" for m in modes], "delay median / p95 (samples)", "detected",
            "switches (max per trial)", "wrong switches", *[f"m after fault [{m}]" for m in modes]]
    rows = []
    groups = [(lb.name, [r for r in faults if r["limb"] == lb.name]) for lb in DISPLAY_ORDER]
    groups = [g for g in groups if g[1]] + [("all", faults)]
    for name, rs in groups:
        sw = [r for r in rs if r["mode"] == "switch"] or [r for r in rs if r["mode"] == modes[0]]
        d = [r["delay_samples"] for r in sw if r["delay_samples"] is not None]
        row = [name if name != "all" else "**all**", str(len(sw))]
        for m in modes:
            mr = [r for r in rs if r["mode"] == m]
            row.append(f"{sum(r['upright'] for r in mr)}/{len(mr)}")
        row += [f"{_f(_pct(d, 50), '{:.1f}')} / {_f(_pct(d, 95), '{:.1f}')}", f"{len(d)}/{len(sw)}"]
        s = [r for r in rs if r["mode"] == "switch"]
        row += ["-", "-"] if not s else [
            f"{sum(int(r['switches']) for r in s)} ({max(int(r['switches']) for r in s)})",
            str(sum(any(not g.endswith(r["limb"]) for _, g in r.get("switch_log", [])) for r in s))]
        for m in modes:
            dist = [r["distance_after_fault_m"] for r in rs if r["mode"] == m and r["distance_after_fault_m"] is not None]
            row.append(_f(_pct(dist, 50), "{:.2f}"))
        rows.append(row)
    return head, rows


def intact_summary(results: Sequence[dict]) -> dict | None:
    """The intact trials run in closed loop: hours of pronking, trials alarmed, false switches (per hour)."""
    rs = [r for r in results if r["limb"] == "N" and r["mode"] == "switch"]
    if not rs:
        return None
    hours = sum(float(r.get("gait_s", 0.0)) for r in rs) / 3600.0
    switches = sum(int(r["switches"]) for r in rs)
    return {"trials": len(rs), "hours": hours, "alarmed": sum(r["false_alarm_ms"] is not None for r in rs),
            "false_switches": switches, "false_switches_per_hour": switches / hours if hours > 0 else None,
            "upright": f"{sum(r['upright'] for r in rs)}/{len(rs)}"}


def render_intact(results: Sequence[dict]) -> str:
    s = intact_summary(results)
    if s is None:
        return ""
    return ("| intact trials | hours of pronking | trials with an alarm | false switches | per hour | upright |\n"
            "|---|---|---|---|---|---|\n"
            f"| {s['trials']} | {s['hours']:.2f} | {s['alarmed']} | {s['false_switches']} | "
            f"{_f(s['false_switches_per_hour'], '{:.1f}')} | {s['upright']} |")


def render_table(results: Sequence[dict]) -> str:
    """Per lost-limb trial: detection delay, upright and distance after the fault, per mode."""
    by = {}
    for r in results:
        if r["limb"] == "N":
            continue
        by.setdefault((r["limb"], r.get("seed", 0), r["trial"]), {})[r["mode"]] = r
    modes = [m for m in MODES if any(m in v for v in by.values())]
    head = ["limb", "seed:trial", "delay ms (samples)", "switches (first, ms after fault)", "caution ms"]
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
        if sw is None:
            nsw, caut = "-", "-"
        else:
            first = sw.get("switched_ms")
            nsw = str(sw.get("switches", "-")) + ("" if first is None else
                                                   f" ({first - sw['fault_time_ms']:.0f}: {sw['switched_to']})")
            c = sw.get("caution_ms")
            caut = "-" if c is None else f"{c - sw['fault_time_ms']:.0f}"
        row = [limb, f"{seed}:{trial}", delay, nsw, caut]
        for m in modes:
            r = rs.get(m)
            row += ["-" if r is None else ("yes" if r["upright"] else f"no ({_f(r['fell_at_s'], '{:.1f}')} s)"),
                    "-" if r is None else _f(r["distance_after_fault_m"], "{:.2f}")]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def summary(results: Sequence[dict]) -> dict:
    intact = intact_summary(results)
    results = [r for r in results if r["limb"] != "N"]
    sw = [r for r in results if r["mode"] == "switch"]
    d = np.array([r["delay_samples"] for r in sw if r["delay_samples"] is not None], dtype=float)
    out = {"trials": len(sw), "detected": int(d.size),
           "delay_samples_median": float(np.median(d)) if d.size else None,
           "delay_samples_p95": float(np.percentile(d, 95)) if d.size else None,
           "false_alarms": sum(r["false_alarm_ms"] is not None for r in sw),
           "switches_total": sum(int(r.get("switches", 0)) for r in sw),
           "switches_max": max((int(r.get("switches", 0)) for r in sw), default=0),
           "wrong_switches": sum(r.get("switched_to") is not None and not r["switched_to"].endswith(r["limb"])
                                 for r in sw)}
    for m in MODES:
        rs = [r for r in results if r["mode"] == m]
        if rs:
            out[f"upright_{m}"] = f"{sum(r['upright'] for r in rs)}/{len(rs)}"
    if intact is not None:
        out["intact"] = intact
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
    p.add_argument("--intact", action="store_true",
                   help="with --closed-loop: run the preset's intact trials instead (mode switch), and report "
                        "the false alarms and false switches per hour of intact pronking (--preset intact-hour)")
    p.add_argument("--modes", default=",".join(MODES), metavar="M,...",
                   help=f"with --closed-loop: which of {','.join(MODES)} to run (default all)")
    p.add_argument("--switch-policy", choices=("staged", "legacy"), default="staged",
                   help="with --closed-loop: 'staged' (default): slow down at the first alarm, switch to the "
                        "tripod once the verdict holds with confidence and the leg's own current agrees, then "
                        "lock the isolation (SwitchPolicy); 'legacy': switch at once on every new limb verdict")
    p.add_argument("--caution-speed-scale", type=float, default=None, metavar="F",
                   help="with --closed-loop and the staged policy: at the first alarm, before the limb is known, "
                        "scale the forward speed by F (0 < F <= 1; default: no caution step)")
    p.add_argument("--switch-hold-ms", type=float, default=None, metavar="MS",
                   help="with --closed-loop: the lost-limb verdict must hold for MS ms before the switch "
                        f"(default: the policy's, {SwitchPolicy().hold_ms:g} ms)")
    p.add_argument("--no-gait", action="store_true",
                   help="with --closed-loop: do not tell the monitor the controller's gait (no loss signature, "
                        "no tripod levels after a switch: the earlier monitor), for comparison")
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
    intact = bool(getattr(args, "intact", False))
    specs = closed_loop_specs(getattr(args, "preset", "quick") or "quick", seed=int(getattr(args, "seed", 1)),
                              limbs=parse_limbs(args.limbs), per_limb=args.per_limb, intact=intact)

    def progress(rs):
        for r in rs:
            what = "intact" if r["limb"] == "N" else f"lost {r['limb']}"
            print(f"closed loop: trial {r['trial']} {what} [{r['mode']}]: delay "
                  f"{_f(r['delay_ms'])} ms, upright {r['upright']}, {_f(r['distance_after_fault_m'], '{:.2f}')} m "
                  "after the fault", file=sys.stderr, flush=True)

    modes = [m.strip() for m in (getattr(args, "modes", None) or ",".join(MODES)).split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise InputError(f"--modes: unknown mode(s) {bad}; choose from {list(MODES)}")
    if intact:
        modes = ["switch"]  # without a fault the three modes are one
    print(f"closed loop: {len(specs)} {'intact' if intact else 'mid-run fault'} trial(s) of preset {getattr(args, 'preset', 'quick')!r}, "
          f"seed {getattr(args, 'seed', 1)} (use a seed the model was not trained on), modes {modes}",
          file=sys.stderr, flush=True)
    policy = SwitchPolicy.legacy() if getattr(args, "switch_policy", "staged") == "legacy" else SwitchPolicy()
    hold = getattr(args, "switch_hold_ms", None)
    if hold is not None:
        if hold < 0:
            raise InputError("--switch-hold-ms must be >= 0")
        policy = dataclasses.replace(policy, hold_ms=float(hold))
    caution = getattr(args, "caution_speed_scale", None)
    if caution is not None:
        if not 0 < caution <= 1:
            raise InputError("--caution-speed-scale must be in (0, 1]")
        policy = dataclasses.replace(policy, caution_speed_scale=float(caution))
    uncalibrated = bool(getattr(args, "uncalibrated", False))
    if uncalibrated:
        print(f"closed loop: {UNCALIBRATED_NOTE}", file=sys.stderr, flush=True)
    results = run_closed_loop(model, specs, modes=modes, jobs=int(getattr(args, "jobs", 1) or 1),
                              policy=policy, progress=progress, uncalibrated=uncalibrated,
                              tell_gait=not getattr(args, "no_gait", False))
    if uncalibrated:
        print(UNCALIBRATED_NOTE)
    if intact:
        print(render_intact(results))
    else:
        print(render_table(results))
        print()
        print(render_per_limb(results))
    print(json.dumps(summary(results)))
    if args.closed_loop_json:
        atomic_write_text(args.closed_loop_json, json.dumps(results, indent=1) + "\n")
    args._json_doc = {"summary": summary(results), "results": results}  # the CLI's --json
    return 0


__all__ = ["ClosedLoopResult", "GaitSwitcher", "SwitchPolicy", "MODES", "closed_loop_specs", "intact_summary",
           "per_limb_table", "render_intact", "render_per_limb", "render_table", "run_closed_loop", "summary", "add_arguments",
           "run_from_args"]
