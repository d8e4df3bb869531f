"""A trial: the records of one capture, per limb, and their alignment onto one tick grid.

The signals a limb reports are data (``Trial.channels``), not constants: a log
format with other channels only needs another channel list.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from limbwatch.limbs import ARRAY_ORDER, Limb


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
    "time_backwards",  # a record older than the limb's previous record
)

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

    @property
    def n_ticks(self) -> int:
        return int(self.time_s.shape[0])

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
        """The tick rate read from the data.

        A first estimate is the mean interval between a limb's records, over the
        intervals within 50 % of the median (single ticks, not gaps); the
        number of intervals over a limb's whole span is then rounded with it, and
        the span divided by that count (robust to jitter, rounding of the time
        stamps and dropped ticks). The median over limbs is the trial's rate.
        """
        dts = []
        for r in self.records.values():
            if len(r) < 2:
                continue
            d = np.diff(r.time_ms)
            d = d[d > 0]
            if d.size == 0:
                continue
            med = float(np.median(d))
            dt0 = float(d[(d > 0.5 * med) & (d < 1.5 * med)].mean())  # ticks only: no gaps
            span = float(r.time_ms[-1] - r.time_ms[0])
            dts.append(span / max(1, round(span / dt0)))
        if not dts:
            return float("nan")
        return 1000.0 / float(np.median(dts))

    @property
    def duration_s(self) -> float:
        ends = [float(r.time_ms[-1]) for r in self.records.values() if len(r)]
        return (max(ends) - self.t0_ms) / 1000.0 if ends else 0.0

    def grid(self, rate_hz: float | None = None) -> Grid:
        """Align the limbs onto one grid at ``rate_hz`` (read from the data by default).

        Each record goes to the nearest tick; a second record of the same limb on a
        tick is dropped and counted in ``Grid.duplicates``.
        """
        limbs = self.limbs
        n_ch = len(self.channels)
        rate = self.rate_hz() if rate_hz is None else float(rate_hz)
        t0 = self.t0_ms
        if not limbs or not np.isfinite(rate):
            n_ticks = 1 if limbs else 0
            values = np.full((n_ticks, len(limbs), n_ch), np.nan)
            present = np.zeros((n_ticks, len(limbs)), dtype=bool)
            for j, limb in enumerate(limbs):
                values[0, j] = self.records[limb].values[0]
                present[0, j] = True
            return Grid(np.zeros(n_ticks), values, present, limbs, self.channels,
                        rate if np.isfinite(rate) else 0.0, t0, motion=self.motion)
        dt_ms = 1000.0 / rate
        ticks = {limb: np.rint((self.records[limb].time_ms - t0) / dt_ms).astype(np.int64) for limb in limbs}
        n_ticks = int(max(int(k[-1]) for k in ticks.values())) + 1
        values = np.full((n_ticks, len(limbs), n_ch), np.nan)
        present = np.zeros((n_ticks, len(limbs)), dtype=bool)
        duplicates = 0
        for j, limb in enumerate(limbs):
            k = ticks[limb]
            first = np.ones(k.shape[0], dtype=bool)
            first[1:] = k[1:] != k[:-1]
            duplicates += int((~first).sum())
            values[k[first], j, :] = self.records[limb].values[first]
            present[k[first], j] = True
        time_s = np.arange(n_ticks) * (dt_ms / 1000.0)
        return Grid(time_s, values, present, limbs, self.channels, rate, t0, duplicates=duplicates,
                    motion=self.motion)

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
