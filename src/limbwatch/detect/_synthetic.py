"""A tiny synthetic pronking gait, for unit tests and benchmarks that must not wait for the simulator.

It is not a physics model: each limb's extension swings at the hop frequency, the
hip currents peak in stance, and a lost limb (no toe, no ground contact) swings
wider with almost no stance current while the other three carry more load. The
robot stands still before and after the gait, as in a real capture.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from limbwatch.dataset import write_manifest
from limbwatch.limbs import ARRAY_ORDER, Condition
from limbwatch.logs import write_log
from limbwatch.trial import Trial

GAITS = ("pronk", "trot", "bound")


def synthetic_trial(condition: Condition, *, seed: int, duration_s: float = 16.0, rest_s: float = 2.0,
                    rate_hz: float = 60.0, fault_time_s: float | None = None,
                    t0_ms: float = 1000.0, gait: str = "pronk") -> Trial:
    """One trial: rest, gait, rest. ``fault_time_s`` (from the start) makes it a mid-run fault.

    ``gait``: ``pronk`` (all legs nearly in phase), ``trot`` (diagonal pairs in anti-phase, faster)
    or ``bound`` (front and back pairs in anti-phase, slower, longer stride): a "policy" a
    model can be held out on."""
    if gait not in GAITS:
        raise ValueError(f"unknown synthetic gait {gait!r}; choose from {GAITS}")
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    moving = (t >= rest_s) & (t < duration_s - rest_s)
    freq = rng.uniform(2.2, 2.8) * {"pronk": 1.0, "trot": 1.25, "bound": 0.8}[gait]
    amp = rng.uniform(0.027, 0.033) * {"pronk": 1.0, "trot": 0.8, "bound": 1.2}[gait]
    phi = 2 * np.pi * freq * (t - rest_s)
    lost = condition.limb
    values = np.zeros((n, 4, 4))
    for j, limb in enumerate(ARRAY_ORDER):
        delta = {"pronk": 0.15 * j, "trot": (0.0, np.pi, np.pi, 0.0)[j], "bound": (0.0, 0.0, np.pi, np.pi)[j]}[gait]
        faulty = np.zeros(n, bool)
        if lost is not None:
            faulty[:] = True if fault_time_s is None else t >= fault_time_s
        is_lost = faulty & (limb == lost)
        load = np.where(faulty & (limb != lost), 4.0 / 3.0, 1.0)
        a = np.where(is_lost, amp * 1.8, amp)
        ph = phi + delta + np.where(is_lost, 0.9, 0.0)
        pos = 0.17 + a * np.cos(ph)
        vel = -a * 2 * np.pi * freq * np.sin(ph)
        stance = np.maximum(0.0, -np.sin(ph))
        alpha = np.where(is_lost, 1.0 + 1.2 * np.sin(ph), 2.0 + 9.0 * stance * load)
        beta = np.where(is_lost, 1.0 - 1.0 * np.cos(ph), 2.0 + 6.0 * np.maximum(0.0, -np.sin(ph) + 0.3 * np.cos(ph)) * load)
        rest_pos = 0.15
        values[:, j, 0] = np.where(moving, pos, rest_pos) + rng.normal(0, 1e-3, n)
        values[:, j, 1] = np.where(moving, vel, 0.0) + rng.normal(0, 3e-3, n)
        values[:, j, 2] = np.where(moving, alpha, 1.5) + rng.normal(0, 0.3, n)
        values[:, j, 3] = np.where(moving, beta, 1.5) + rng.normal(0, 0.3, n)
    time_ms = t0_ms + 1000.0 * t
    return Trial.from_arrays(time_ms, values, source=f"synthetic-{condition.value}-{seed}")


def write_synthetic_dataset(folder: str | Path, *, seed: int = 0,
                            trials_per_condition: Mapping[Condition, int] | None = None,
                            midrun_per_fault: int = 0, duration_s: float = 16.0,
                            gaits: tuple[str, ...] | None = None) -> Path:
    """A dataset folder (logs + ``manifest.csv``) of synthetic trials; with ``gaits``, every condition's
    trials are written once per gait (the manifest's ``policy`` column names it)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    counts = trials_per_condition or {Condition.N: 10, Condition.LF: 5, Condition.RF: 5,
                                      Condition.LB: 5, Condition.RB: 5}
    rows = []
    k = 0
    for gait in gaits or (None,):
        for cond, count in counts.items():
            for i in range(count + (midrun_per_fault if not cond.is_intact else 0)):
                midrun = i >= count
                fault_s = duration_s / 2 if midrun else None
                trial = synthetic_trial(cond, seed=seed * 100_003 + k, duration_s=duration_s, fault_time_s=fault_s,
                                        gait=gait or "pronk")
                tag = f"{gait}_" if gait else ""
                name = f"{tag}{cond.value}_{i:03d}{'_midrun' if midrun else ''}.txt"
                write_log(trial, folder / name)
                row = {"file": name, "condition": cond.value, "trial": f"{tag}{cond.value}-{i}",
                       "fault_time_ms": None if fault_s is None else 1000.0 + 1000.0 * fault_s}
                if gait:
                    row["policy"] = gait
                rows.append(row)
                k += 1
    write_manifest(folder / "manifest.csv", rows)
    return folder
