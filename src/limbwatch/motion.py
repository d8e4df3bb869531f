"""When the robot is in motion: pronking, as opposed to standing before and after the gait.

The rule, on the signals only (never on the manifest):

1. Align the limbs on the tick grid; hold the last record over gaps.
2. Per limb, the RMS of the extension velocity over a centred window of
   ``window_s`` seconds; average over the limbs.
3. A tick is in motion when that average exceeds ``velocity_rms_mps``. A standing
   robot's legs are held still (velocity is sensor noise, a few mm/s); a pronking
   one's extension swings at about a metre per second.
4. Rest gaps shorter than ``min_rest_s`` inside motion are motion (a pause in the
   hop), and motion bouts shorter than ``min_bout_s`` are rest (a shuffle, a bump).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.trial import Grid, Trial


MAX_VELOCITY_MPS = 1000.0


@dataclass(frozen=True)
class MotionRule:
    """``velocity_rms_mps`` / ``velocity_channel``: ``None`` takes the data's own (``Grid.motion``, from the
    robot profile: the Minitaur's extension velocity above 0.1 m/s)."""

    window_s: float = 0.5
    velocity_rms_mps: float | None = None
    min_rest_s: float = 0.5
    min_bout_s: float = 1.0
    velocity_channel: str | None = None


def _runs(mask: np.ndarray, value: bool) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[False], mask == value, [False]]).astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def motion_energy(grid: Grid, rule: MotionRule = MotionRule()) -> np.ndarray:
    """The limb-averaged windowed RMS of the velocity channel, per tick (m/s)."""
    g = grid.filled("hold") if grid.missing else grid
    # A velocity beyond +-1000 m/s is a garbled number (a leg moves at a few m/s): it counts as
    # 1000 m/s, so that its square cannot overflow and poison the running sums of the whole trial.
    v = np.clip(g.values[:, :, g.channel_index(rule.velocity_channel or g.motion.channel)],
                -MAX_VELOCITY_MPS, MAX_VELOCITY_MPS)
    if v.shape[0] == 0:
        return np.zeros(0)
    w = max(1, int(round(rule.window_s * g.rate_hz)))
    c = np.cumsum(np.concatenate([np.zeros((1, v.shape[1])), v**2]), axis=0)
    t = np.arange(v.shape[0])
    lo = np.clip(t - w // 2, 0, v.shape[0])
    hi = np.clip(t - w // 2 + w, 0, v.shape[0])
    ms = (c[hi] - c[lo]) / np.maximum(hi - lo, 1)[:, None]
    return np.sqrt(np.maximum(ms, 0.0)).mean(axis=1)


def in_motion(trial: Trial | Grid, rule: MotionRule = MotionRule()) -> np.ndarray:
    """A boolean per tick of ``trial.grid()``: True where the robot is pronking."""
    grid = trial.grid() if isinstance(trial, Trial) else trial
    if grid.n_ticks == 0:
        return np.zeros(0, dtype=bool)
    thr = rule.velocity_rms_mps if rule.velocity_rms_mps is not None else grid.motion.rms_threshold
    moving = motion_energy(grid, rule) > thr
    rate = grid.rate_hz
    for s, e in _runs(moving, False):
        if 0 < s and e < moving.size and (e - s) < rule.min_rest_s * rate:
            moving[s:e] = True
    for s, e in _runs(moving, True):
        if (e - s) < rule.min_bout_s * rate:
            moving[s:e] = False
    return moving
