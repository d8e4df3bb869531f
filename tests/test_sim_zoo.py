"""The simulator's gait zoo: cyclic gaits, varied ground and robots, controller-unaware lost limbs (issue 11)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from dataclasses import replace

import pytest

from limbwatch.errors import SimulationError
from limbwatch.limbs import Condition, Limb
from limbwatch.sim import dataset as ds
from limbwatch.sim.cyclic import CYCLIC_GAITS, GaitKind
from limbwatch.sim.engine import TrialSpec, run_trial
from limbwatch.sim.robot import Terrain


def _flat(kind: GaitKind, speed: float, **kw) -> TrialSpec:
    return TrialSpec(index=0, seed=0, gait_kind=kind, label=kind.value, speed_mps=speed, gait_s=kw.pop("gait_s", 3.0),
                     stand_before_s=0.8, stand_after_s=0.8, clean=True, **kw)


# -- specs (no physics) -----------------------------------------------------------------------


def test_zoo_specs_name_the_gait_and_cover_every_lost_limb_controller():
    specs = ds.preset_specs("zoo")
    assert len(specs) == ds.PRESETS["zoo"].n_trials
    labels = {s.label for s in specs}
    assert labels == {"pronk", "bound", "trot", "walk"}
    for gait in labels:
        mine = [s for s in specs if s.label == gait]
        conds = {(s.condition, s.is_midrun) for s in mine}
        assert {(c, False) for c in Condition} <= conds
        assert {(c, True) for c in ds.LOST_CONDITIONS} <= conds
    pronk_lost = [s for s in specs if s.label == "pronk" and s.lost_limb and not s.is_midrun]
    controllers = {s.gait.lost_leg if s.controller_aware else None for s in pronk_lost}
    assert controllers == set(ds.PRONK_LOST_CONTROLLERS)  # stow, touchdown, follow and the unaware pronk
    # Gaits without a tripedal gait: their lost-limb trials are controller-unaware; mid-run losses everywhere.
    assert not any(s.controller_aware for s in specs if s.label != "pronk")
    assert not any(s.controller_aware for s in specs if s.is_midrun)
    v = ds.ZOO_VARIATION
    for s in specs:
        assert v["slope_deg"][0] <= s.terrain.slope_deg <= v["slope_deg"][1]
        assert 0.0 <= s.terrain.roughness_m <= v["roughness_m"][1] and not s.terrain.is_plane
        assert v["body_mass_scale"][0] <= s.body_mass_scale <= v["body_mass_scale"][1]
        assert v["friction"][0] <= s.friction <= v["friction"][1]
        assert v["latency_ms"][0] <= s.latency_steps <= v["latency_ms"][1]
    # The draws vary: slopes of both signs, more than one latency.
    assert min(s.terrain.slope_deg for s in specs) < -5 < 5 < max(s.terrain.slope_deg for s in specs)
    assert len({s.latency_steps for s in specs}) > 2


def test_pronk_presets_keep_their_policy_column():
    specs = ds.preset_specs("quick")
    assert {s.policy_label for s in specs} == {"fixed", "raibert"}
    assert all(s.gait_kind is GaitKind.PRONK and s.terrain.is_plane and s.label is None for s in specs)


@pytest.mark.parametrize("gaits", [["gallop"], ["trot", "Walk2"], []])
def test_bad_gait_names_are_refused_before_anything_is_written(gaits, tmp_path):
    out = tmp_path / "never"
    with pytest.raises(SimulationError, match="gait"):
        ds.simulate_dataset(out, preset="zoo-tiny", gaits=gaits)
    assert not out.exists()


def test_gaits_need_a_zoo_preset_and_the_cli_refuses_bad_names(tmp_path):
    with pytest.raises(SimulationError, match="zoo preset"):
        ds.preset_specs("quick", gaits=["trot"])
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "limbwatch.cli", "simulate", "--preset", "zoo-tiny",
                           "--gaits", "trot,gallop", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 4 and "gallop" in proc.stderr
    assert not out.exists()


def test_a_cyclic_gait_has_no_tripedal_gait():
    with pytest.raises(SimulationError, match="tripedal"):
        TrialSpec(index=0, seed=0, condition=Condition.LF, gait_kind=GaitKind.TROT, tripedal=True)


# -- physics ----------------------------------------------------------------------------------


def test_the_height_field_has_the_drawn_slope():
    import pybullet as p

    from limbwatch.sim.robot import _load_terrain

    cid = p.connect(p.DIRECT)
    try:
        terrain = Terrain(slope_deg=-8.0, roughness_m=0.0, heightfield=True)
        body, z0 = _load_terrain(p, cid, terrain)
        for x in (-2.0, 0.0, 3.0, 10.0):
            hit = p.rayTest((x, 0.0, 5.0), (x, 0.0, -5.0), physicsClientId=cid)[0]
            assert hit[0] == body
            assert hit[3][2] == pytest.approx(x * math.tan(math.radians(-8.0)), abs=0.01)
        assert z0 == pytest.approx(0.0, abs=1e-6)
    finally:
        p.disconnect(cid)


@pytest.mark.parametrize("kind,speed", [(GaitKind.BOUND, 0.3), (GaitKind.TROT, 0.35), (GaitKind.WALK, 0.18)])
def test_each_cyclic_gait_stays_upright_and_walks_forward_on_flat_ground(kind, speed):
    run = run_trial(_flat(kind, speed))
    assert run.upright
    # The stride carries it forward: measured 0.85-1.07 of the command on flat ground (docs/simulator.md); the
    # floor is 0.10 below the lowest measured (it was 0.5, a robot crawling at half the command passed).
    assert run.forward_speed_mps > 0.75 * speed, run.forward_speed_mps / speed
    # One cycle per period of the gait's clock.
    assert run.hop_frequency_hz == pytest.approx(CYCLIC_GAITS[kind].frequency_hz, rel=0.2)
    # All four legs carry load in turn (an unloaded leg's motors draw ~1-2 A RMS).
    assert (run.rms_current_a > 5.0).all()


@pytest.mark.parametrize("kind,latency_steps", [(GaitKind.PRONK, 0), (GaitKind.TROT, 3)])
def test_an_unaware_controller_keeps_the_quadrupedal_gait_running_with_the_leg_gone(kind, latency_steps):
    # With latency: the gait sees the legs late, the joint servo does not (a delayed PD on the stump's
    # near-massless links chattered at 15-28 A RMS).
    spec = _flat(kind, 0.3, condition=Condition.LF, tripedal=False, gait_s=2.5, latency_steps=latency_steps)
    seen = []
    run = run_trial(spec, on_step=lambda k, robot, ctl, *a: seen.append((ctl.lost, robot.lost.copy()))
                    if k == 1000 else None)
    assert seen and seen[0][0] is None and seen[0][1] == {Limb.LF}  # the leg is gone, the controller unaware
    assert run.hop_frequency_hz > 2.0  # still pronking/trotting (the tripod bounce is not used)
    grid = run.trial.grid()
    lf = grid.limbs.index(Limb.LF)
    t = grid.time_s
    moving = (t > spec.gait_start_s + 0.5) & (t < spec.gait_start_s + spec.gait_s)
    ext = grid.values[moving, :, 0]
    others = [j for j in range(4) if j != lf]
    # The lost leg's motors still run the gait's extension cycle ...
    assert ext[:, lf].std() > 0.3 * ext[:, others].std(axis=0).min()
    # ... unloaded: it draws clearly less current than any leg that carries the body (the pronk's
    # thrust still drives the unloaded motors hard: ~12 A RMS against 20-30 A).
    assert run.rms_current_a[lf] < 0.7 * run.rms_current_a[others].min()


def test_a_zoo_trial_is_deterministic(tmp_path):
    spec = replace(ds.preset_specs("zoo-tiny", gaits=["walk"])[1], gait_s=1.5)  # a mid-run loss, rough slope
    assert spec.latency_steps > 0 or spec.terrain.roughness_m > 0
    a = ds.simulate_one(spec)
    b = ds.simulate_one(spec)
    assert a[1] == b[1]


def test_a_zoo_dataset_names_the_gait_in_the_policy_column(tmp_path):
    out = ds.simulate_dataset(tmp_path / "z", preset="zoo-tiny", gaits=["trot", "bound"], jobs=2)
    rows = list(csv.DictReader((out / "manifest.csv").open()))
    assert [r["policy"] for r in rows] == ["trot", "trot", "bound", "bound"]
    side = list(csv.DictReader((out / ds.TRIALS_SIDECAR).open()))
    assert [r["file"] for r in side] == [r["file"] for r in rows]
    assert [r["controller"] for r in side] == ["intact", "unaware", "intact", "unaware"]
    assert all(r["gait"] == m["policy"] for r, m in zip(side, rows))
    import json

    report = json.loads((out / "validation.json").read_text())
    assert set(report["zoo"]) == {"trot", "bound"}
    assert report["zoo"]["trot"]["groups"]["N"]["upright_share"] == 1.0
