"""Closed loop in the simulator: the monitor on the robot's own 60 Hz record switches its gait.

One short mid-run fault trial per lost limb (the quick preset's, gait cut to 6 s), the
default model trained on the quick preset. What is checked is the loop: every record
reaches the monitor, nothing is alarmed before the fault, an alarm comes after it, and
the controller switches to the tripod gait of exactly the verdict the monitor gave,
when it gave it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from limbwatch.limbs import Limb
from limbwatch.verdict import Verdict, recovery_gait


@pytest.fixture(scope="module")
def model(default_model: Path) -> Path:
    """The default model trained on the quick preset (conftest, shared)."""
    return default_model


def test_closed_loop_switches_to_the_verdicts_tripod_after_the_fault(model: Path):
    from limbwatch.diagnose import load_diagnoser
    from limbwatch.stream.closed_loop import _run_one, closed_loop_specs, render_table

    specs = closed_loop_specs("quick", seed=1, per_limb=1)  # not the training seed
    assert sorted(s.lost_limb.name for s in specs) == sorted(lb.name for lb in Limb)
    results = []
    for spec in specs:
        short = dataclasses.replace(spec, gait_s=6.0, fault_time_s=2.5, stand_before_s=1.0, stand_after_s=1.0)
        r = _run_one(short, load_diagnoser(model), "switch")
        results.append(r.to_dict())
        verdicts = [e for e in r.events if e["event"] == "verdict"]
        assert verdicts[0]["verdict"] == "N"
        assert r.false_alarm_ms is None, r.events  # nothing before the fault
        alarms = [e for e in verdicts if e["verdict"] != "N"]
        assert alarms and alarms[0]["time_ms"] >= r.fault_time_ms
        tripods = [e for e in alarms if Verdict.parse(e["verdict"]).limb is not None]
        assert tripods, r.events
        # the controller did what the first lost-limb verdict asked, at that tick
        assert r.switched_ms == tripods[0]["time_ms"]
        assert r.switched_to == str(recovery_gait(Verdict.parse(tripods[0]["verdict"]))) == tripods[0]["recovery_gait"]
        assert r.distance_after_fault_m is not None and r.distance_after_fault_m >= 0
    print("\n" + render_table(results))
