"""The Minitaur's fault kinds (issue 13): a weak and a locked motor besides a lost limb, and the spare gait.

The physics signatures are read from the plant (the 1 kHz ``on_step`` record: the true motor angles and winding
currents), on short trials that share one module-scoped set of runs; the manifest and determinism on one small
custom fault-kind dataset.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from limbwatch.dataset import read_manifest
from limbwatch.errors import SimulationError
from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb
from limbwatch.sim import motor as mot
from limbwatch.sim.dataset import FAULT_MANIFEST_COLUMNS, PRESETS, FaultPreset, preset_specs, simulate_dataset
from limbwatch.sim.engine import TrialSpec, random_spec, run_trial, weak_current_limits
from limbwatch.sim.gaits import FRONT_SIGN, LEFT_SIGN, GaitParams, Policy, PronkController

GAIT_S = 2.5
FAULT_S = 1.2  # gait time of the mid-run faults
#: One small fault-kind dataset: an intact trial, each kind once mid-run (2.5 s of gait).
MINI = FaultPreset("mini", intact=1, per_limb_kind=0, midrun_per_kind=1, gait_s=(GAIT_S, GAIT_S),
                   stand_s=(0.6, 0.6))


def _base() -> TrialSpec:
    return random_spec(3, 0, Condition.N, gait_s=GAIT_S, stand_s=(0.6, 0.6), clean=True, policy=Policy.FIXED)


def _weak(spec: TrialSpec, limb: Limb = Limb.RF, motor: str = "alpha", midrun: bool = False) -> TrialSpec:
    return replace(spec, condition=Condition[limb.name], fault=FaultKind.WEAK, fault_motor=motor, weak_scale=0.35,
                   fault_time_s=FAULT_S if midrun else None, tripedal=not midrun)


def _locked(spec: TrialSpec, limb: Limb = Limb.LB, motor: str = "beta", midrun: bool = False) -> TrialSpec:
    return replace(spec, condition=Condition[limb.name], fault=FaultKind.LOCKED, fault_motor=motor,
                   fault_time_s=FAULT_S if midrun else None, tripedal=not midrun)


def _record(spec: TrialSpec):
    """``(run, steps (n,), q (n, 8), current (n, 8))`` of the physically integrated window."""
    rows = []
    run = run_trial(spec, on_step=lambda k, robot, ctl, b, q, dq, cur: rows.append((k, q.copy(), cur.copy())))
    return run, np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows])


@pytest.fixture(scope="module")
def runs() -> dict:
    base = _base()
    specs = {"intact": base, "weak": _weak(base), "locked": _locked(base), "weak@midrun": _weak(base, midrun=True),
             "locked@midrun": _locked(base, midrun=True), "spare": replace(base, spare=Limb.RF)}
    return {name: (spec, *_record(spec)) for name, spec in specs.items()}


def _gait(k: np.ndarray) -> np.ndarray:
    return (k >= 0) & (k < int(round(GAIT_S * 1000)))


def test_a_weak_motor_never_passes_its_reduced_limit_while_the_healthy_ones_do(runs):
    spec, run, k, q, cur = runs["weak"]
    m = spec.fault_motor_index
    limit = weak_current_limits(spec)[m]
    assert limit == pytest.approx(0.35 * mot.RATED_CURRENT_A)
    g = _gait(k)
    # The driver clips the winding current: the weak motor reaches its limit (the pronk asks for more) and never
    # passes it, also before the gait (a whole-trial fault is there from the first step).
    assert np.abs(cur[:, m]).max() <= limit + 1e-9
    assert np.mean(np.abs(cur[g, m]) >= limit - 1e-9) > 0.01
    # The same motor of the other legs, unlimited, goes beyond it at times.
    for j in range(4):
        if 2 * j != m:
            assert np.abs(cur[g, 2 * j]).max() > limit + 5.0


def test_a_weak_motor_mid_run_is_limited_only_from_the_fault(runs):
    spec, run, k, q, cur = runs["weak@midrun"]
    m = spec.fault_motor_index
    limit = weak_current_limits(spec)[m]
    f = int(round(FAULT_S * 1000))
    assert np.abs(cur[k >= f, m]).max() <= limit + 1e-9
    assert np.abs(cur[_gait(k) & (k < f), m]).max() > limit + 5.0


def test_a_locked_motor_holds_its_angle_while_the_others_move(runs):
    spec, run, k, q, cur = runs["locked"]
    m = spec.fault_motor_index
    g = _gait(k)
    # Seized from the robot's placement in its stand pose: constant over the whole window (within 5 mrad, the
    # jam's position constraint), while every other motor swings by tenths of a radian in the pronk.
    assert np.ptp(q[:, m]) < 5e-3
    others = [i for i in range(8) if i != m]
    assert np.ptp(q[g][:, others], axis=0).min() > 0.1
    # The driver keeps commanding current through its PD law into the stalled motor: its current is large
    # (the other motor of its leg alone cannot put the leg where the gait asks) and reaches the end of the
    # curve the controller's model commands, 60 A times the battery's share of the nominal 16 V.
    stall = mot.RATED_CURRENT_A * spec.battery_v / mot.NOMINAL_MOTOR.battery_v
    assert np.abs(cur[g, m]).max() > 0.9 * stall
    assert np.abs(cur[g, m]).max() <= stall * 1.02


def test_a_locked_motor_mid_run_moves_before_the_fault_and_not_after(runs):
    spec, run, k, q, cur = runs["locked@midrun"]
    m = spec.fault_motor_index
    f = int(round(FAULT_S * 1000))
    assert np.ptp(q[_gait(k) & (k < f), m]) > 0.1
    assert np.ptp(q[k >= f, m]) < 5e-3


@pytest.mark.parametrize("kind", ["weak@midrun", "locked@midrun"])
def test_before_a_mid_run_fault_the_trial_is_the_intact_one(runs, kind):
    spec, run, k, q, cur = runs[kind]
    _, intact, ki, qi, ci = runs["intact"]
    f = int(round(FAULT_S * 1000))
    before, after = k < f, k >= f
    np.testing.assert_array_equal(q[before], qi[before])
    np.testing.assert_array_equal(cur[before], ci[before])
    assert not np.array_equal(cur[after], ci[after])
    # The logged records too, up to the fault's tick (the fault strikes at the step of gait time FAULT_S).
    t_fault_ms = spec.fault_time_ms
    for limb in ARRAY_ORDER:
        a, b = run.trial.records[limb], intact.trial.records[limb]
        sel = a.time_ms < t_fault_ms - 20
        assert sel.sum() > 60 * (spec.stand_before_s + FAULT_S) - 5
        np.testing.assert_array_equal(a.time_ms[sel], b.time_ms[sel])
        np.testing.assert_array_equal(a.values[sel], b.values[sel])


def test_the_spare_gait_puts_less_load_on_the_spared_leg(runs):
    _, plain, *_ = runs["intact"]
    spec, spare, k, q, cur = runs["spare"]
    j = ARRAY_ORDER.index(Limb.RF)
    share = PronkController(spec.gait, spec.policy, spec.speed_mps, spare=Limb.RF).thrust_share
    up = share > 1.0  # the legs that take up what the spared ones give up
    # The spared leg's RMS current (its stance thrust) drops; the legs that take up the load carry more.
    assert spare.rms_current_a[j] < 0.85 * plain.rms_current_a[j]
    assert up.any() and np.all(spare.rms_current_a[up] > plain.rms_current_a[up])
    assert spare.upright


def test_the_spare_gait_scales_the_spared_legs_thrust_set_point():
    g = GaitParams()
    ctl = PronkController(g, Policy.FIXED, 0.4, spare=Limb.LB)
    j = ARRAY_ORDER.index(Limb.LB)
    assert ctl.thrust_share[j] == pytest.approx(g.spare_load_share)
    assert ctl.thrust_share.sum() == pytest.approx(4.0)  # the summed thrust set point is the plain pronk's
    assert ctl.stance_stiffness[j] == pytest.approx(g.spare_load_share)
    # Balanced (the default): the diagonal (RF) is spared as much, so the set points put no roll or pitch moment.
    assert ctl.thrust_share[ARRAY_ORDER.index(Limb.RF)] == pytest.approx(g.spare_load_share)
    assert float(ctl.thrust_share @ FRONT_SIGN) == pytest.approx(0.0)
    assert float(ctl.thrust_share @ LEFT_SIGN) == pytest.approx(0.0)
    ctl.set_tripedal(Limb.RF)  # a switch to the tripod ends the spare gait
    assert ctl.spare is None and ctl.stance_stiffness.tolist() == [1.0] * 4
    ctl.set_spare(None)
    assert ctl.spare is None and ctl.lost is None and ctl.thrust_share.tolist() == [1.0] * 4
    with pytest.raises(ValueError):
        PronkController(g, Policy.FIXED, 0.4, lost=Limb.LF, spare=Limb.LB)


def test_the_spare_gait_can_be_switched_on_at_run_time():
    spec = replace(_base(), gait_s=1.0)
    seen = []

    def on_tick(tick, control):
        if control.spared_limb_assumed is None and tick.time_ms > spec.boot_ms + (spec.stand_before_s + 0.5) * 1000:
            control.set_spare(Limb.LF)
        seen.append(control.spared_limb_assumed)

    run = run_trial(spec, on_tick=on_tick)
    assert seen[0] is None and seen[-1] is Limb.LF
    assert run.switches == []  # the tripedal switches' record is untouched


def test_fault_kinds_are_checked():
    base = _base()
    with pytest.raises(SimulationError, match="fault_motor"):
        replace(base, condition=Condition.LF, fault=FaultKind.WEAK)
    with pytest.raises(SimulationError, match="intact"):
        replace(base, fault=FaultKind.LOCKED, fault_motor="alpha")
    with pytest.raises(SimulationError, match="Minitaur"):
        replace(base, condition=Condition.LF, fault=FaultKind.LOWER)
    with pytest.raises(SimulationError, match="weak_scale"):
        replace(base, condition=Condition.LF, fault=FaultKind.WEAK, fault_motor="beta", weak_scale=0.0)
    with pytest.raises(SimulationError, match="spare"):
        replace(base, condition=Condition.LF, fault=FaultKind.LOST, spare=Limb.RF)


def test_the_fault_presets_plan_every_limb_and_kind():
    specs = preset_specs("faults-quick", seed=0)
    assert len(specs) == PRESETS["faults-quick"].n_trials == 4 + 12 + 3
    whole = {(s.condition.name, s.fault_kind.value) for s in specs if s.has_fault and not s.is_midrun}
    assert whole == {(c, k) for c in ("LF", "RF", "LB", "RB") for k in ("lost", "weak", "locked")}
    assert sorted(s.fault_kind.value for s in specs if s.is_midrun) == ["locked", "lost", "weak"]
    for s in specs:
        if s.fault_kind in (FaultKind.WEAK, FaultKind.LOCKED):
            assert s.fault_motor in ("alpha", "beta")
        if s.fault_kind is FaultKind.WEAK:
            assert 0.3 <= s.weak_scale <= 0.5
        # A whole-trial lost limb runs the tripedal gait, as in the pronk presets; no other fault does.
        assert s.controller_aware == (s.fault_kind is FaultKind.LOST and not s.is_midrun)
    paper = preset_specs("faults", seed=0)
    assert len(paper) == 20 + 36 + 12 and all(25.0 <= s.gait_s <= 40.0 for s in paper)
    with pytest.raises(SimulationError):
        preset_specs("faults-quick", gaits=["trot"])


@pytest.fixture(scope="module")
def mini(tmp_path_factory) -> Path:
    return simulate_dataset(tmp_path_factory.mktemp("faults") / "mini", preset=MINI, seed=0, jobs=2, clean=False)


def test_the_manifest_names_each_trials_fault_kind_and_motor(mini):
    rows = list(csv.DictReader((mini / "manifest.csv").open()))
    assert tuple(rows[0]) == FAULT_MANIFEST_COLUMNS
    got = [(r["condition"], r["fault"], r["fault_motor"], bool(r["fault_time_ms"])) for r in rows]
    assert got[0] == ("N", "", "", False)
    assert [g[1] for g in got[1:]] == ["lost", "weak", "locked"]
    assert got[1][2] == "" and all(g[2] in ("alpha", "beta") and g[3] for g in got[2:])
    # The dataset reader keeps the new columns in the trial's meta (what the Diagnoser's kind classifier reads).
    infos = read_manifest(mini / "manifest.csv")
    assert [i.meta.get("fault") for i in infos] == ["", "lost", "weak", "locked"]


def test_the_validation_reports_each_kind(mini):
    import json

    report = json.loads((mini / "validation.json").read_text())
    assert set(report["kinds"]) == {"N", "lost@midrun", "weak@midrun", "locked@midrun"}
    assert all(report["kinds"][k]["trials"] == 1 for k in report["kinds"])
    assert {t["fault"] for t in report["trials"]} == {"", "lost", "weak", "locked"}
    # The pronk presets' per-condition summary holds only the intact and lost-limb trials.
    assert sum(c["trials"] for c in report["conditions"].values()) == 2


def test_same_seed_same_bytes(mini, tmp_path):
    again = simulate_dataset(tmp_path / "again", preset=MINI, seed=0, jobs=1, clean=False)
    files = sorted(p.relative_to(mini) for p in mini.rglob("*") if p.is_file() and p.name != "timing.json")
    assert len(files) == 4 + 2
    for f in files:
        assert (again / f).read_bytes() == (mini / f).read_bytes(), f


def test_the_cli_offers_the_fault_presets(tmp_path, capsys):
    from limbwatch.cli import main

    # The preset is one of simulate's choices (argparse would exit 2 on an unknown one) and reaches the
    # simulator, which refuses a zoo option for it before any trial runs (exit 4, nothing written).
    assert main(["simulate", "--preset", "faults-quick", "--gaits", "trot", "--out", str(tmp_path / "x"),
                 "--no-progress"]) == SimulationError.exit_code == 4
    assert "pronk only" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
