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


@pytest.fixture(scope="module")
def short_runs(model: Path) -> dict:
    """The quick preset's mid-run trials of seed 1 (one per lost limb, gait cut to 6 s), with the legacy
    switcher and with the staged response (:class:`SwitchPolicy` defaults, with the caution step on)."""
    from limbwatch.workflow.model import read_diagnoser
    from limbwatch.workflow.closed_loop import SwitchPolicy, _run_one, closed_loop_specs

    specs = closed_loop_specs("quick", seed=1, per_limb=1)  # not the training seed
    assert sorted(s.lost_limb.name for s in specs) == sorted(lb.name for lb in Limb)
    out: dict = {"legacy": [], "staged": []}
    for spec in specs:
        short = dataclasses.replace(spec, gait_s=6.0, fault_time_s=2.5, stand_before_s=1.0, stand_after_s=1.0)
        for name, pol in (("legacy", SwitchPolicy.legacy()), ("staged", SwitchPolicy(caution_speed_scale=0.5))):
            out[name].append(_run_one(short, read_diagnoser(model), "switch", policy=pol))
    return out


def test_closed_loop_switches_to_the_verdicts_tripod_after_the_fault(short_runs):
    from limbwatch.workflow.closed_loop import render_table

    results = []
    for r in short_runs["legacy"]:
        results.append(r.to_dict())
        verdicts = [e for e in r.events if e["event"] == "verdict"]
        assert verdicts[0]["verdict"] == "N"
        assert r.false_alarm_ms is None, r.events  # nothing before the fault
        alarms = [e for e in verdicts if e["verdict"] != "N"]
        assert alarms and alarms[0]["time_ms"] >= r.fault_time_ms
        tripods = [e for e in alarms if Verdict.parse(e["verdict"]).limb is not None]
        assert tripods, r.events
        # the first limb the monitor names is the one that was lost (a Diagnoser naming a working leg fails here)
        assert tripods[0]["verdict"] == r.limb, (r.limb, tripods[0])
        assert r.switched_to == f"tripod_no_{r.limb}"
        # the controller did what the first lost-limb verdict asked, at that tick
        assert r.switched_ms == tripods[0]["time_ms"]
        assert r.switched_to == str(recovery_gait(Verdict.parse(tripods[0]["verdict"]))) == tripods[0]["recovery_gait"]
        assert r.distance_after_fault_m is not None and r.distance_after_fault_m >= 0
        assert r.caution_ms is None  # the legacy switcher has no caution step
    print("\n" + render_table(results))


def test_staged_response_cautions_at_the_alarm_and_folds_only_the_lost_leg(short_runs):
    from limbwatch.workflow.closed_loop import SwitchPolicy, render_table, summary

    pol = SwitchPolicy(caution_speed_scale=0.5)
    results = [r.to_dict() for r in short_runs["staged"]]
    for r in short_runs["staged"]:
        verdicts = [e for e in r.events if e["event"] == "verdict"]
        alarms = [e for e in verdicts if e["verdict"] != "N"]
        assert alarms and alarms[0]["time_ms"] >= r.fault_time_ms
        # stage 1 at the first alarm, before the limb is known or named
        assert r.caution_ms == alarms[0]["time_ms"]
        # a wrong isolation folds no working leg: any tripod is the lost leg's, once
        assert r.switches <= 1
        if r.switched_to is not None:
            assert r.switched_to == f"tripod_no_{r.limb}", r.events
            named = [e for e in alarms if e["recovery_gait"] == r.switched_to and e["time_ms"] <= r.switched_ms]
            assert named and r.switched_ms - named[0]["time_ms"] >= pol.hold_ms - 1e-6
        # the monitor names the lost limb, and the tripod of that limb follows
        assert r.detected_ms is not None, r.events
        assert r.switched_to == f"tripod_no_{r.limb}", r.switch_log
        assert r.switched_ms is not None and r.switched_ms >= r.detected_ms
        wrong = [e for e in alarms if e["recovery_gait"].startswith("tripod_no_")
                 and not e["recovery_gait"].endswith(r.limb)]
        if wrong:
            assert r.blocked.get("own_signals", 0) > 0 or r.switched_ms is not None and \
                r.switched_ms < wrong[0]["time_ms"]
        # the controller told the monitor the tripod: no verdict after the switch names another limb
        if r.switched_ms is not None:
            after = [e for e in alarms if e["time_ms"] > r.switched_ms]
            assert all(e["verdict"] == r.limb for e in after), after
    s = summary(results)
    assert s["wrong_switches"] == 0 and s["switches_max"] <= 1 and s["detected"] == s["trials"] == len(results), s
    print("\n" + render_table(results))


_DIAGONAL = {Limb.LF: Limb.RB, Limb.RB: Limb.LF, Limb.RF: Limb.LB, Limb.LB: Limb.RF}


class _NamesAWorkingLeg:
    """A scorer that, whenever the Diagnoser names a limb, names ``wrong`` (a working leg) instead, with full
    confidence: a wrong isolation, to see that the staged response folds no working leg."""

    def __init__(self, inner, wrong: Limb):
        self.inner = inner
        self.wrong = wrong

    def reset(self):
        self.inner.reset()

    def set_gait(self, gait):
        self.inner.set_gait(gait)

    def update_one(self, tick):
        a = self.inner.update_one(tick)
        if a.verdict.limb is None:
            return a
        return dataclasses.replace(a, verdict=Verdict.of(self.wrong), confidence=1.0)


def test_a_wrong_isolation_folds_no_working_leg(model):
    """A confident verdict for a working leg (which still carries its share of the load) is blocked by the
    leg's own current: no tripod folds it; the physics simulator runs the trial (one mid-run loss per limb)."""
    from limbwatch.workflow.closed_loop import SwitchPolicy, _run_one, closed_loop_specs
    from limbwatch.workflow.model import read_diagnoser

    for spec in closed_loop_specs("quick", seed=1, per_limb=1, limbs=[Limb.LF, Limb.RB]):
        short = dataclasses.replace(spec, gait_s=5.0, fault_time_s=2.5, stand_before_s=1.0, stand_after_s=1.0)
        wrong = _DIAGONAL[spec.lost_limb]
        r = _run_one(short, _NamesAWorkingLeg(read_diagnoser(model), wrong), "switch", policy=SwitchPolicy())
        named = [e for e in r.events if e["event"] == "verdict" and e["verdict"] not in ("N", "unknown")]
        assert named and all(e["verdict"] == wrong.name for e in named)
        assert r.switched_to is None and r.switches == 0, r.switch_log  # the working leg was never folded
        assert r.blocked.get("own_signals", 0) > 0


def test_intact_trials_in_closed_loop_count_false_switches(model, capsys):
    """``simulate --closed-loop MODEL --preset tiny --intact``: the preset's intact trial, run in the loop (the
    physics simulator), reported as hours of pronking, alarms and false switches, in the table and the JSON."""
    import json

    from limbwatch.workflow.cli import main

    capsys.readouterr()
    assert main(["simulate", "--closed-loop", str(model), "--preset", "tiny", "--seed", "3", "--intact",
                 "--jobs", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| intact trials | hours of pronking |")
    s = json.loads(out[-1])["intact"]
    assert s["trials"] == 1 and s["hours"] > 0 and s["false_switches"] == 0 and s["alarmed"] == 0
