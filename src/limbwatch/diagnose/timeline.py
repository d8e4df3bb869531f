"""The timeline of one diagnosed trial: what the legs did, what the Diagnoser made of it, and when.

One figure, on a shared time axis in seconds from the start of the trial:

1. per limb (LF, RF, LB, RB), its extension (m, left axis, the limb's colour) and its
   two hip motor currents (A, right axis, grey: alpha solid, beta dashed);
2. each limb's evidence: the slow EWMA of its normalised log-score ``z`` (in standard
   deviations of its intact scores; what the Diagnoser's isolation reads), with the
   ticks that are not evidence (at rest, landing) shaded;
3. the alarm statistic divided by its threshold ``h``, against the threshold (1);
4. the verdict over time as a coloured band (N, the limb named lost, unknown).

The fault time (when the trial's manifest gives one) and the first alarm are vertical
lines through every panel. :func:`plot_timeline` is pure (arrays in, PNG bytes out);
:func:`trial_timeline` runs a :class:`~limbwatch.diagnose.diagnoser.Diagnoser` over a
trial and gathers those arrays.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.detect.features import TrialFeatures
from limbwatch.limbs import DISPLAY_ORDER

#: Limb colours (the verdict band uses the same colour for "that limb lost").
LIMB_COLOURS = {"LF": "#1f77b4", "RF": "#ff7f0e", "LB": "#2ca02c", "RB": "#9467bd"}
VERDICT_COLOURS = {"N": "#d9d9d9", "unknown": "#555555", **LIMB_COLOURS}
FAULT_COLOUR = "#d62728"
LIMB_NAMES = tuple(lb.name for lb in DISPLAY_ORDER)


@dataclass(frozen=True, eq=False)
class TimelineData:
    """The arrays of one trial's timeline; per-limb arrays have one column per name in ``limbs``."""

    time_s: np.ndarray  # (T,) seconds from the start of the trial
    extension_m: np.ndarray  # (T, 4)
    current_alpha_a: np.ndarray  # (T, 4)
    current_beta_a: np.ndarray  # (T, 4)
    evidence: np.ndarray  # (T, 4) slow EWMA of z, intact standard deviations
    statistic: np.ndarray  # (T,) detection statistic / h
    verdict: np.ndarray  # (T,) str: N, LF, RF, LB, RB or unknown
    gate: np.ndarray  # (T,) bool: the tick is evidence
    fault_time_s: float | None = None
    alarm_time_s: float | None = None
    limbs: tuple[str, ...] = LIMB_NAMES
    title: str = ""


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index runs where ``mask`` is True."""
    d = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _edges(t: np.ndarray) -> np.ndarray:
    """Tick edges (T + 1,): each tick spans half-way to its neighbours."""
    if t.size == 0:
        return np.zeros(1)
    if t.size == 1:
        return np.array([t[0] - 0.5 / 60, t[0] + 0.5 / 60])
    mid = (t[1:] + t[:-1]) / 2
    return np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])


def _check(data: TimelineData) -> int:
    T = data.time_s.shape[0]
    for name in ("extension_m", "current_alpha_a", "current_beta_a", "evidence"):
        a = getattr(data, name)
        if a.shape != (T, len(data.limbs)):
            raise ValueError(f"timeline: {name} has shape {a.shape}, expected {(T, len(data.limbs))}")
    for name in ("statistic", "verdict", "gate"):
        if getattr(data, name).shape != (T,):
            raise ValueError(f"timeline: {name} has shape {getattr(data, name).shape}, expected {(T,)}")
    return T


def timeline_figure(data: TimelineData):
    """The matplotlib figure of :func:`plot_timeline`."""
    plt = _plt()
    _check(data)
    t = np.asarray(data.time_s, dtype=np.float64)
    edges = _edges(t)
    nl = len(data.limbs)
    heights = [1.0] * nl + [1.3, 1.1, 0.35]
    fig, axes = plt.subplots(nl + 3, 1, figsize=(12, 1.15 * nl + 3.4), sharex=True,
                             gridspec_kw={"height_ratios": heights, "hspace": 0.12})
    not_gate = [(edges[a], edges[b]) for a, b in _runs(~np.asarray(data.gate, dtype=bool))]
    _signal_panels(plt, axes[:nl], data, t)
    _shade(axes[nl], not_gate)
    _evidence_panel(axes[nl], data, t)
    _shade(axes[nl + 1], not_gate)
    _statistic_panel(axes[nl + 1], data, t)
    _verdict_panel(plt, axes[nl + 2], data, edges)
    if t.size:
        axes[nl + 2].set_xlim(edges[0], edges[-1])
    if data.title:
        fig.suptitle(data.title, fontsize=11, y=0.995)
    return fig


def _shade(ax, spans: list[tuple[float, float]]) -> None:
    """Grey spans where the ticks are not evidence."""
    for a, b in spans:
        ax.axvspan(a, b, color="#e2e2e2", lw=0, zorder=0)


def _marks(ax, data: TimelineData) -> None:
    """The fault time and the first alarm as vertical lines."""
    if data.fault_time_s is not None:
        ax.axvline(data.fault_time_s, color=FAULT_COLOUR, lw=1.6, ls="--", zorder=5)
    if data.alarm_time_s is not None:
        ax.axvline(data.alarm_time_s, color="k", lw=1.2, ls=":", zorder=5)


def _signal_panels(plt, axes, data: TimelineData, t: np.ndarray) -> None:
    """1. per limb, its extension (left axis, the limb's colour) and its motor currents (right axis, grey)."""
    cur_lim = np.nanmax(np.abs(np.concatenate([data.current_alpha_a.ravel(), data.current_beta_a.ravel(),
                                               [0.0]])))
    ext = data.extension_m[np.isfinite(data.extension_m)]
    ext_lim = (float(ext.min()), float(ext.max())) if ext.size else (0.0, 1.0)
    pad = 0.08 * max(ext_lim[1] - ext_lim[0], 1e-3)
    for j, name in enumerate(data.limbs):
        ax = axes[j]
        colour = LIMB_COLOURS.get(name, "k")
        ax.plot(t, data.extension_m[:, j], color=colour, lw=1.1)
        ax.set_ylim(ext_lim[0] - pad, ext_lim[1] + pad)
        ax.set_ylabel("ext. (m)", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.text(0.005, 0.93, name, transform=ax.transAxes, fontsize=13, fontweight="bold", color=colour,
                va="top", ha="left", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1})
        tw = ax.twinx()
        tw.plot(t, data.current_alpha_a[:, j], color="#7f7f7f", lw=0.6, alpha=0.8)
        tw.plot(t, data.current_beta_a[:, j], color="#7f7f7f", lw=0.6, alpha=0.8, ls="--")
        if np.isfinite(cur_lim) and cur_lim > 0:
            tw.set_ylim(-1.1 * cur_lim, 1.1 * cur_lim)
        tw.set_ylabel("current (A)", fontsize=8)
        tw.tick_params(labelsize=8)
        _marks(ax, data)
    axes[0].legend(handles=[plt.Line2D([], [], color="k", lw=1.1, label="extension (limb colour, left axis)"),
                            plt.Line2D([], [], color="#7f7f7f", lw=0.8, label="motor current alpha (right axis)"),
                            plt.Line2D([], [], color="#7f7f7f", lw=0.8, ls="--",
                                       label="motor current beta (right axis)")],
                   loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, fontsize=8, frameon=False)


def _evidence_panel(ax, data: TimelineData, t: np.ndarray) -> None:
    """2. each limb's evidence (intact standard deviations)."""
    for j, name in enumerate(data.limbs):
        col = data.evidence[:, j]
        if np.isfinite(col).any():
            ax.plot(t, col, color=LIMB_COLOURS.get(name, "k"), lw=1.3, label=name)
    ax.axhline(0.0, color="#999999", lw=0.6)
    ax.set_ylabel("evidence\n(intact σ)", fontsize=8)
    ax.tick_params(labelsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8, ncol=len(data.limbs), frameon=True)
    _marks(ax, data)


def _statistic_panel(ax, data: TimelineData, t: np.ndarray) -> None:
    """3. the alarm statistic over its threshold, against 1."""
    ax.plot(t, data.statistic, color="k", lw=1.3, label="alarm statistic / h")
    ax.axhline(1.0, color=FAULT_COLOUR, lw=1.0, label="threshold (alarm above 1)")
    top = float(np.nanmax(np.concatenate([np.asarray(data.statistic, float), [1.0]])))
    ax.set_ylim(-0.05 * max(top, 1.2), 1.1 * max(top, 1.2))
    ax.set_ylabel("statistic / h", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    _marks(ax, data)


def _verdict_panel(plt, ax, data: TimelineData, edges: np.ndarray) -> None:
    """4. the verdict over time as a coloured band, with the figure's legend of verdicts and marks below."""
    verdict = np.asarray(data.verdict).astype(str)
    seen = []
    for v in dict.fromkeys(verdict.tolist()):
        for a, b in _runs(verdict == v):
            ax.axvspan(edges[a], edges[b], color=VERDICT_COLOURS.get(v, "#000000"), lw=0)
        seen.append(v)
    ax.set_yticks([])
    ax.set_ylabel("verdict", fontsize=8, rotation=0, ha="right", va="center")
    _marks(ax, data)
    handles = _verdict_legend(plt, data, seen)
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -1.9), ncol=len(handles), fontsize=8,
              frameon=False)
    ax.set_xlabel("time since the start of the trial (s)", fontsize=9)
    ax.tick_params(labelsize=8)


def _verdict_legend(plt, data: TimelineData, seen: list[str]) -> list:
    from matplotlib.patches import Patch

    order = ["N", *data.limbs, "unknown"]
    handles = [Patch(color=VERDICT_COLOURS.get(v, "#000000"), label="N (intact)" if v == "N" else
                     ("unknown" if v == "unknown" else f"{v} lost")) for v in order if v in seen]
    if data.fault_time_s is not None:
        handles.append(plt.Line2D([], [], color=FAULT_COLOUR, lw=1.6, ls="--", label="fault"))
    if data.alarm_time_s is not None:
        handles.append(plt.Line2D([], [], color="k", lw=1.2, ls=":", label="first alarm"))
    handles.append(Patch(color="#e2e2e2", label="not evidence (rest, landing)"))
    return handles


def plot_timeline(data: TimelineData) -> bytes:
    """The timeline figure of one trial as PNG bytes."""
    fig = timeline_figure(data)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    return buf.getvalue()


def _limb_columns(features: TrialFeatures, channel: str, limbs: Sequence[str]) -> np.ndarray:
    g = features.grid
    out = np.full((g.n_ticks, len(limbs)), np.nan)
    try:
        c = g.channel_index(channel)
    except KeyError:
        return out
    have = {lb.name: j for j, lb in enumerate(g.limbs)}
    for k, name in enumerate(limbs):
        if name in have:
            out[:, k] = g.values[:, have[name], c]
    return out


def trial_label(features: TrialFeatures) -> str:
    """``LF/trial_017.txt (trial 17)``: the file (and its folder) and the manifest's trial id, when known."""
    info = features.info
    if info is None:
        return features.name
    path = Path(info.path)
    label = f"{path.parent.name}/{path.name}" if path.parent.name else path.name
    return f"{label} (trial {info.trial_id})" if info.trial_id else label


def _fmt_s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} s"


def trial_timeline(diagnoser, features: TrialFeatures, *, title: str | None = None):
    """Diagnose ``features`` and gather its :class:`TimelineData`; returns ``(assessment, data)``."""
    from limbwatch.diagnose.diagnoser import TRACE_VERDICTS
    from limbwatch.limbs import Limb

    a = diagnoser.diagnose_trial(features)
    tr = a.trace
    g = features.grid
    limbs = LIMB_NAMES
    cols = [Limb[n].code for n in limbs]  # trace arrays are in array (code) order
    info = features.info
    fault_ms = None if info is None else info.fault_time_ms
    fault_s = None if fault_ms is None else (float(fault_ms) - g.t0_ms) / 1000.0
    alarm_s = None if a.alarm_time_ms is None else (float(a.alarm_time_ms) - g.t0_ms) / 1000.0
    if title is None:
        cond = features.condition
        truth = "unlabelled" if cond is None else ("intact (N)" if cond.is_intact else
                                                   f"{cond.value} lost " + (f"at {fault_s:.2f} s" if fault_s
                                                                            is not None else "from the start"))
        title = (f"{trial_label(features)}: {truth}; verdict {a.verdict.value} (confidence {a.confidence:.2f}), "
                 f"first alarm {_fmt_s(alarm_s)}")
    evidence = tr.evidence if tr.evidence is not None else np.full((g.n_ticks, 4), np.nan)
    data = TimelineData(
        time_s=np.asarray(g.time_s, dtype=np.float64),
        extension_m=_limb_columns(features, "position_m", limbs),
        current_alpha_a=_limb_columns(features, "current_alpha_A", limbs),
        current_beta_a=_limb_columns(features, "current_beta_A", limbs),
        evidence=evidence[:, cols],
        statistic=np.asarray(tr.statistic, dtype=np.float64),
        verdict=np.array([TRACE_VERDICTS[int(c)].value for c in tr.verdict], dtype=object).astype(str),
        gate=np.asarray(tr.gate, dtype=bool),
        fault_time_s=fault_s, alarm_time_s=alarm_s, limbs=limbs, title=title)
    return a, data


def pick_timeline_trials(features: Sequence[TrialFeatures], per_condition: int = 2) -> list[TrialFeatures]:
    """A few trials per condition (in the order of ``features``), at most ``per_condition`` each: a mid-run
    fault (its fault time is on the timeline) and a whole-trial one in turn."""
    by: dict[str, list[TrialFeatures]] = {}
    for f in features:
        key = "unlabelled" if f.condition is None else f.condition.value
        by.setdefault(key, []).append(f)
    out = []
    for key in [*(c for c in ("N", *LIMB_NAMES) if c in by), *(k for k in by if k not in ("N", *LIMB_NAMES))]:
        mid = [f for f in by[key] if f.info is not None and f.info.is_midrun]
        whole = [f for f in by[key] if not (f.info is not None and f.info.is_midrun)]
        turns = [f for pair in zip(mid, whole) for f in pair]
        rest = mid[len(whole):] + whole[len(mid):]
        out.extend((turns + rest)[:per_condition])
    return out


__all__ = ["TimelineData", "pick_timeline_trials", "plot_timeline", "timeline_figure", "trial_timeline"]
