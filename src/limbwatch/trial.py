"""A trial: the records of one capture, per limb, and their alignment onto one tick grid.

The signals a limb reports are data (``Trial.channels``), not constants: a log
format with other channels only needs another channel list.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from limbwatch.errors import InputError
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.verdict import Tick


@dataclass(frozen=True)
class Channel:
    """One signal a limb reports: its name (with the unit in it) and its unit."""

    name: str
    unit: str
    description: str = ""


#: The four signals per limb of the gait log format v1, in the order of its fields.
LOG_V1_CHANNELS: tuple[Channel, ...] = (
    Channel("position_m", "m", "leg extension, hip axis to toe"),
    Channel("velocity_mps", "m/s", "rate of change of the leg extension"),
    Channel("current_alpha_A", "A", "current of the first hip motor"),
    Channel("current_beta_A", "A", "current of the second hip motor"),
)

@dataclass(frozen=True)
class MotionSpec:
    """Which channel tells that the robot is in motion, and from what windowed RMS (in its unit).

    The motion rule (:mod:`limbwatch.motion`) and the Diagnoser's gate read it from the data, so a
    robot whose velocity channel has another name or unit (a Unitree calf's ``dq`` in rad/s) is
    judged on its own channel. A robot profile (:mod:`limbwatch.profiles`) says it.
    """

    channel: str = "velocity_mps"
    rms_threshold: float = 0.1


#: The Minitaur's: the leg extension velocity, 0.1 m/s RMS (gait log format v1).
MINITAUR_MOTION = MotionSpec()

#: Reasons a line is skipped, in the order the report lists them.
SKIP_REASONS: tuple[str, ...] = (
    "text",  # banner or other text: no record at all
    "truncated",  # a partial line at the start or end of the capture
    "field_count",  # numeric, but not six fields
    "malformed_number",  # six fields, but one of them is not a number (bytes garbled on the wire)
    "non_finite",  # a NaN or infinite value
    "limb_out_of_range",  # limb outside 0-3
    "time_backwards",  # a record older than the limb's previous kept record
    "time_outlier",  # a record ahead of the limb's later records (a garbled timestamp)
)

#: A silence longer than this (controller time) splits a capture: the grid holds its largest part.
MAX_GAP_MS = 60_000.0
#: The most ticks one grid holds: about 19 h at 60 Hz (128 bytes a tick for 4 limbs x 4 channels).
MAX_GRID_TICKS = 1 << 22

MAX_EXAMPLES = 5


@dataclass
class ParseReport:
    """What the reader did with each line of a capture."""

    source: str | None = None
    lines_read: int = 0
    records_kept: int = 0
    header_lines: int = 0
    comment_lines: int = 0
    blank_lines: int = 0
    skipped_by_reason: dict[str, int] = field(default_factory=lambda: {r: 0 for r in SKIP_REASONS})
    examples: dict[str, list[int]] = field(default_factory=lambda: {r: [] for r in SKIP_REASONS})

    @property
    def skipped(self) -> int:
        return sum(self.skipped_by_reason.values())

    def skip(self, reason: str, line: int, count: int = 1) -> None:
        self.skipped_by_reason[reason] = self.skipped_by_reason.get(reason, 0) + count
        ex = self.examples.setdefault(reason, [])
        if len(ex) < MAX_EXAMPLES:
            ex.append(line)

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "lines_read": self.lines_read,
            "records_kept": self.records_kept,
            "header_lines": self.header_lines,
            "comment_lines": self.comment_lines,
            "blank_lines": self.blank_lines,
            "skipped": self.skipped,
            "skipped_by_reason": dict(self.skipped_by_reason),
            "examples": {k: list(v) for k, v in self.examples.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> ParseReport:
        r = cls(
            source=d.get("source"),
            lines_read=int(d["lines_read"]),
            records_kept=int(d["records_kept"]),
            header_lines=int(d.get("header_lines", 0)),
            comment_lines=int(d.get("comment_lines", 0)),
            blank_lines=int(d.get("blank_lines", 0)),
        )
        r.skipped_by_reason.update({k: int(v) for k, v in d["skipped_by_reason"].items()})
        r.examples.update({k: [int(x) for x in v] for k, v in d.get("examples", {}).items()})
        return r


@dataclass(frozen=True, eq=False)
class LimbRecords:
    """The records of one limb, in the order of the capture (time non-decreasing)."""

    time_ms: np.ndarray  # (n,) controller clock, float64
    values: np.ndarray  # (n, n_channels) float64
    lines: np.ndarray | None = None  # (n,) 1-based line number of each record, when read from a file

    def __len__(self) -> int:
        return int(self.time_ms.shape[0])


@dataclass(frozen=True, eq=False)
class Grid:
    """The records of a trial aligned across limbs onto one tick grid.

    ``values[k, j, c]`` is channel ``c`` of limb ``limbs[j]`` at tick ``k``; a
    missing record is NaN there and ``present[k, j]`` is False. Nothing is
    invented: :meth:`filled` does that, explicitly, and counts what it filled.
    """

    time_s: np.ndarray  # (T,) seconds from the start of the trial
    values: np.ndarray  # (T, L, C)
    present: np.ndarray  # (T, L) bool
    limbs: tuple[Limb, ...]
    channels: tuple[Channel, ...]
    rate_hz: float
    t0_ms: float
    filled_count: int = 0
    duplicates: int = 0  # records dropped because another record of that limb fell on the same tick
    motion: MotionSpec = MINITAUR_MOTION
    off_grid: int = 0  # records left out: more than MAX_GAP_MS of silence away from the capture's body

    @property
    def n_ticks(self) -> int:
        return int(self.time_s.shape[0])

    def ticks(self) -> Iterator[Tick]:
        """The grid tick by tick, as a live stream delivers it (controller time in ms, absent limbs NaN)."""
        for k in range(self.n_ticks):
            yield Tick(self.t0_ms + 1000.0 * self.time_s[k], self.values[k], self.present[k], self.limbs)

    @property
    def missing(self) -> int:
        """Cells (tick, limb) with no record."""
        return int((~self.present).sum())

    @property
    def gap_ticks(self) -> int:
        """Ticks at which at least one limb has no record."""
        return int((~self.present).any(axis=1).sum())

    def gap_runs(self) -> list[tuple[Limb, int, int]]:
        """Runs of missing ticks per limb, as ``(limb, first_tick, length)``."""
        runs: list[tuple[Limb, int, int]] = []
        for j, limb in enumerate(self.limbs):
            miss = ~self.present[:, j]
            if not miss.any():
                continue
            d = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
            starts = np.flatnonzero(d == 1)
            ends = np.flatnonzero(d == -1)
            runs.extend((limb, int(s), int(e - s)) for s, e in zip(starts, ends, strict=True))
        return runs

    def limb_index(self, limb: Limb) -> int:
        return self.limbs.index(limb)

    def channel_index(self, name: str) -> int:
        for i, ch in enumerate(self.channels):
            if ch.name == name:
                return i
        raise KeyError(f"no channel {name!r}; channels are {[c.name for c in self.channels]}")

    def filled(self, method: str = "hold") -> Grid:
        """A copy with the missing cells filled, and ``filled_count`` saying how many.

        ``hold`` repeats the limb's last record (the first ones take the next record);
        ``linear`` interpolates in time between the neighbouring records.
        """
        if method not in ("hold", "linear"):
            raise ValueError(f"unknown fill method {method!r}; use 'hold' or 'linear'")
        values = self.values.copy()
        n_filled = 0
        t = np.arange(self.n_ticks)
        for j in range(len(self.limbs)):
            have = self.present[:, j]
            if have.all() or not have.any():
                continue
            n_filled += int((~have).sum())
            idx = np.flatnonzero(have)
            if method == "linear":
                for c in range(values.shape[2]):
                    values[:, j, c] = np.interp(t, idx, self.values[idx, j, c])
            else:
                pos = np.searchsorted(idx, t, side="right") - 1
                pos = np.clip(pos, 0, len(idx) - 1)
                values[:, j, :] = self.values[idx[pos], j, :]
        return dataclasses.replace(self, values=values, filled_count=self.filled_count + n_filled)


@dataclass(frozen=True, eq=False)
class Trial:
    """Every kept record of one capture, per limb, with the report of how it was read."""

    records: Mapping[Limb, LimbRecords]
    channels: tuple[Channel, ...] = LOG_V1_CHANNELS
    source: str | None = None
    report: ParseReport = field(default_factory=ParseReport)
    motion: MotionSpec = MINITAUR_MOTION
    limb_names: Mapping[Limb, str] | None = None  # the robot's own names (a profile's ``FR``), when not LF/RF/LB/RB

    @property
    def limbs(self) -> tuple[Limb, ...]:
        """The limbs with at least one record, in array order."""
        return tuple(limb for limb in ARRAY_ORDER if limb in self.records and len(self.records[limb]))

    @property
    def n_records(self) -> int:
        return sum(len(r) for r in self.records.values())

    @property
    def t0_ms(self) -> float:
        """The controller time of the trial's first record: time zero of the trial."""
        firsts = [float(r.time_ms[0]) for r in self.records.values() if len(r)]
        return min(firsts) if firsts else 0.0

    def time_s(self, limb: Limb) -> np.ndarray:
        return (self.records[limb].time_ms - self.t0_ms) / 1000.0

    def rate_hz(self) -> float:
        """The tick rate read from the data (NaN when no limb has two records at different times).

        Per limb, over its positive intervals: a first estimate is the mean of the
        intervals within 50 % of the median (single ticks, not gaps; the median
        itself when no interval is that close, as in a capture whose times jump at
        random); the number of intervals over the limb's whole span is then rounded
        with it, and the span divided by that count (robust to jitter, rounding of
        the time stamps and dropped ticks). The median over limbs is the trial's rate.
        Duplicated times, a single record and non-finite times give no interval.
        """
        dts = []
        for r in self.records.values():
            t = np.asarray(r.time_ms, dtype=np.float64)
            t = t[np.isfinite(t)]
            if t.size < 2:
                continue
            d = np.diff(np.sort(t))
            d = d[d > 0]
            if d.size == 0:
                continue
            med = float(np.median(d))
            near = d[(d > 0.5 * med) & (d < 1.5 * med)]  # ticks only: no gaps
            dt0 = float(near.mean()) if near.size else med
            span = float(t.max() - t.min())
            n = span / dt0
            dt = span / round(n) if np.isfinite(n) and n >= 1 else dt0
            if np.isfinite(dt) and dt > 0:
                dts.append(dt)
        if not dts:
            return float("nan")
        rate = 1000.0 / float(np.median(dts))
        return rate if np.isfinite(rate) and rate > 0 else float("nan")

    @property
    def duration_s(self) -> float:
        ends = [float(r.time_ms[-1]) for r in self.records.values() if len(r)]
        return (max(ends) - self.t0_ms) / 1000.0 if ends else 0.0

    def body(self, max_gap_ms: float = MAX_GAP_MS) -> tuple[Trial, int]:
        """The capture's body and how many records lie outside it.

        The records of all limbs, in time order, are cut wherever the controller
        time jumps by more than ``max_gap_ms``; the part with the most records (the
        earliest of equals) is the body. A capture without such a silence is its own
        body. A garbled time stamp that survived the reader (a limb's first or last
        record far from the others) falls outside, and so do the records on the far
        side of a silence that long (a second capture in one file: the larger is kept).
        """
        limbs = self.limbs
        if not limbs:
            return self, 0
        t = np.concatenate([self.records[lb].time_ms for lb in limbs])
        t = np.sort(t[np.isfinite(t)])
        if t.size == 0:
            return self, 0
        cut = np.flatnonzero(np.diff(t) > max_gap_ms)
        if cut.size == 0 and t.size == self.n_records:
            return self, 0
        starts = np.concatenate([[0], cut + 1])
        ends = np.concatenate([cut + 1, [t.size]])
        k = int(np.argmax(ends - starts))
        lo, hi = float(t[starts[k]]), float(t[ends[k] - 1])
        records: dict[Limb, LimbRecords] = {}
        outside = 0
        for lb in limbs:
            r = self.records[lb]
            keep = (r.time_ms >= lo) & (r.time_ms <= hi)
            outside += int((~keep).sum())
            if keep.any():
                records[lb] = LimbRecords(r.time_ms[keep], r.values[keep],
                                          None if r.lines is None else r.lines[keep])
        if outside == 0:
            return self, 0
        return dataclasses.replace(self, records=records), outside

    def grid(self, rate_hz: float | None = None, *, max_gap_ms: float = MAX_GAP_MS,
             max_ticks: int = MAX_GRID_TICKS) -> Grid:
        """Align the limbs onto one grid at ``rate_hz`` (read from the data by default).

        Each record goes to the nearest tick; a second record of the same limb on a
        tick is dropped and counted in ``Grid.duplicates``. The grid spans the
        capture's :meth:`body`: records more than ``max_gap_ms`` of silence away from
        it are left out and counted in ``Grid.off_grid`` (a garbled time stamp must
        not stretch the grid over years). A body that would still need more than
        ``max_ticks`` ticks raises :class:`~limbwatch.errors.InputError` naming the
        file, its span and the rate (time stamps that follow no tick), rather than
        allocating the grid.
        """
        trial, off_grid = self.body(max_gap_ms)
        limbs = trial.limbs
        n_ch = len(trial.channels)
        rate = trial.rate_hz() if rate_hz is None else float(rate_hz)
        t0 = trial.t0_ms
        if not limbs or not (np.isfinite(rate) and rate > 0):
            # No rate (every limb's records share one time): one tick; the other records are duplicates.
            n_ticks = 1 if limbs else 0
            values = np.full((n_ticks, len(limbs), n_ch), np.nan)
            present = np.zeros((n_ticks, len(limbs)), dtype=bool)
            for j, limb in enumerate(limbs):
                values[0, j] = trial.records[limb].values[0]
                present[0, j] = True
            dup = sum(len(trial.records[lb]) - 1 for lb in limbs)
            return Grid(np.zeros(n_ticks), values, present, limbs, trial.channels,
                        rate if np.isfinite(rate) and rate > 0 else 0.0, t0, duplicates=dup, off_grid=off_grid,
                        motion=trial.motion)
        dt_ms = 1000.0 / rate
        span_ms = max(float(trial.records[lb].time_ms[-1]) for lb in limbs) - t0
        n_float = span_ms / dt_ms + 1.0
        if not np.isfinite(n_float) or n_float > max_ticks:
            raise InputError(
                f"the records span {span_ms / 1000.0:.4g} s of controller time: at the {rate:.4g} Hz "
                f"read from them that is {n_float:.3g} ticks, more than the {max_ticks} a grid holds "
                f"(time stamps garbled, or no steady tick rate)", path=self.source)
        ticks = {limb: np.rint((trial.records[limb].time_ms - t0) / dt_ms).astype(np.int64) for limb in limbs}
        n_ticks = int(max(int(k.max()) for k in ticks.values())) + 1
        values = np.full((n_ticks, len(limbs), n_ch), np.nan)
        present = np.zeros((n_ticks, len(limbs)), dtype=bool)
        duplicates = 0
        for j, limb in enumerate(limbs):
            k = ticks[limb]
            first = np.ones(k.shape[0], dtype=bool)
            first[1:] = k[1:] != k[:-1]
            duplicates += int((~first).sum())
            values[k[first], j, :] = trial.records[limb].values[first]
            present[k[first], j] = True
        time_s = np.arange(n_ticks) * (dt_ms / 1000.0)
        return Grid(time_s, values, present, limbs, trial.channels, rate, t0, duplicates=duplicates,
                    off_grid=off_grid, motion=trial.motion)

    @classmethod
    def from_arrays(
        cls,
        time_ms: np.ndarray,
        values: np.ndarray,
        *,
        limbs: Sequence[Limb] = ARRAY_ORDER,
        channels: Sequence[Channel] = LOG_V1_CHANNELS,
        present: np.ndarray | None = None,
        source: str | None = None,
        motion: MotionSpec = MINITAUR_MOTION,
    ) -> Trial:
        """A trial from gridded arrays: ``time_ms`` (T,) or (T, L), ``values`` (T, L, C).

        ``present`` (T, L) marks which cells are records (all by default).
        """
        values = np.asarray(values, dtype=np.float64)
        time_ms = np.asarray(time_ms, dtype=np.float64)
        if values.ndim != 3 or values.shape[1] != len(limbs) or values.shape[2] != len(channels):
            raise ValueError(
                f"values must be (T, {len(limbs)}, {len(channels)}), got {values.shape}")
        if time_ms.ndim == 1:
            time_ms = np.repeat(time_ms[:, None], len(limbs), axis=1)
        mask = np.ones(values.shape[:2], dtype=bool) if present is None else np.asarray(present, bool)
        records = {
            limb: LimbRecords(time_ms[mask[:, j], j].copy(), values[mask[:, j], j, :].copy())
            for j, limb in enumerate(limbs)
        }
        report = ParseReport(source=source, records_kept=int(mask.sum()))
        return cls(records=records, channels=tuple(channels), source=source, report=report, motion=motion)
