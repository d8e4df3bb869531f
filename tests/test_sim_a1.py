"""The Unitree A1 simulator: motor model, leg kinematics, JointState CSV, each fault kind's physics, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from limbwatch.errors import InputError, ParseError, SimulationError
from limbwatch.jointcsv import format_joint_csv, is_joint_csv, parse_joint_csv
from limbwatch.limbs import Limb
from limbwatch.sim.a1 import motor as mot
from limbwatch.sim.a1.engine import A1TrialSpec, run_a1_trial
from limbwatch.sim.a1.gait import Gait, leg_fk, leg_ik
from limbwatch.limbs import FaultKind
from limbwatch.sim.a1.robot import JOINTS

# --- motor model -------------------------------------------------------------------------


def test_motor_constants_reproduce_the_cited_torque_speed_line():
    m = mot.A1_MOTOR
    # stall: the driver's current limit gives the 33.5 N·m of the spec
    i, tau = mot.motor_step(1000.0, 0.0)
    assert float(i) == pytest.approx(m.current_limit_a)
    assert float(tau) == pytest.approx(33.5)
    # at the no-load speed the back-EMF eats the whole battery voltage: no forward torque
    _, tau = mot.motor_step(33.5, mot.NO_LOAD_SPEED_RAD_S)
    assert float(tau) == pytest.approx(0.0, abs=1e-9)
    # half-way the available torque is half the stall torque (linear DC motor line, Isaac Lab's DCMotor)
    _, tau = mot.motor_step(1000.0, mot.NO_LOAD_SPEED_RAD_S / 2)
    assert float(tau) == pytest.approx(33.5 / 2)
    # below the limit the torque is the command, and the current is torque / (k_t G)
    i, tau = mot.motor_step(5.0, 3.0)
    assert float(tau) == pytest.approx(5.0)
    assert float(i) == pytest.approx(5.0 / m.joint_torque_per_amp)
    assert m.joint_torque_per_amp == pytest.approx(21.6 / 21.0)


def test_weak_motor_saturates_at_its_share_of_the_limit():
    _, tau = mot.motor_step(np.array([30.0, -30.0, 5.0]), np.zeros(3), current_limit_scale=np.array([0.4, 0.4, 0.4]))
    np.testing.assert_allclose(tau, [0.4 * 33.5, -0.4 * 33.5, 5.0])


def test_leg_inverse_kinematics_inverts_forward_kinematics():
    x = np.array([0.05, -0.06, 0.0, 0.1])
    z = np.array([-0.27, -0.22, -0.33, -0.3])
    th, ca = leg_ik(x, z)
    assert np.all(ca < 0)  # the A1's knee bends backwards (URDF calf range -2.7..-0.92)
    fx, fz = leg_fk(th, ca)
    np.testing.assert_allclose(fx, x, atol=1e-12)
    np.testing.assert_allclose(fz, z, atol=1e-12)


# --- the CSV ------------------------------------------------------------------------------


def _csv(rows=3):
    t = 1000.0 + 2.0 * np.arange(rows)
    v = np.arange(rows * 4 * 12, dtype=float).reshape(rows, 4, 12) / 100.0
    return format_joint_csv(t, v, JOINTS, comments=["test"]), t, v


def test_joint_csv_round_trip_maps_unitree_legs_to_limbs():
    data, t, v = _csv()
    assert is_joint_csv(data)
    trial = parse_joint_csv(data, source="x.csv")
    assert [c.name for c in trial.channels][:4] == ["hip_q_rad", "hip_dq_radps", "hip_tau_Nm", "hip_current_A"]
    assert len(trial.channels) == 12
    # FR is the robot's right front leg: limbwatch's RF; RL is LB
    np.testing.assert_allclose(trial.records[Limb.RF].values, np.round(v[:, 0, :], 3), atol=1e-4)
    np.testing.assert_allclose(trial.records[Limb.LB].values, np.round(v[:, 3, :], 3), atol=1e-4)
    np.testing.assert_allclose(trial.records[Limb.LF].time_ms, t)
    assert trial.report.comment_lines == 1 and trial.report.header_lines == 1
    assert trial.rate_hz() == pytest.approx(500.0)


def test_joint_csv_errors_name_the_line():
    data, _, _ = _csv()
    lines = data.decode().split("\n")
    bad = "\n".join([*lines[:3], lines[3].replace(",", ",abc,", 1).replace(",abc,", ",x", 1), *lines[4:]])
    with pytest.raises(ParseError, match=r"x\.csv:4: .*not a number"):
        parse_joint_csv(bad.encode(), source="x.csv")
    swapped = "\n".join([lines[0], lines[1], lines[3], lines[2], *lines[4:]])
    with pytest.raises(ParseError, match=r":4: time goes backwards"):
        parse_joint_csv(swapped.encode(), source="x.csv")
    short = "\n".join([lines[0], lines[1], lines[2].rsplit(",", 1)[0], *lines[3:]])
    with pytest.raises(ParseError, match=r":3: 48 fields, the header has 49"):
        parse_joint_csv(short.encode(), source="x.csv")
    header = "\n".join([lines[0], lines[1].replace("FR_hip_q_rad", "XX_hip_q_rad"), *lines[2:]])
    assert not is_joint_csv(header.encode())
    with pytest.raises(InputError, match=r":2: the CSV header fits no shipped profile"):
        parse_joint_csv(header.encode(), source="x.csv")


def test_one_joint_csv_reader_for_files_and_bytes(tmp_path):
    """read_any (datasets) and parse_log_bytes (read_log, the cache) read a JointState CSV with the same reader:
    the same Trial; a bad cell costs that limb's record (counted), or raises when read strictly."""
    from limbwatch.logs import parse_log_bytes
    from limbwatch.readers import read_any

    data, _, v = _csv(rows=5)
    (tmp_path / "a.csv").write_bytes(data)
    a, b = read_any(tmp_path / "a.csv"), parse_log_bytes(data, source="a.csv")
    assert a.channels == b.channels and a.limb_names == b.limb_names == {Limb.RF: "FR", Limb.LF: "FL",
                                                                         Limb.RB: "RR", Limb.LB: "RL"}
    for limb in a.records:
        np.testing.assert_array_equal(a.records[limb].values, b.records[limb].values)
        np.testing.assert_array_equal(a.records[limb].lines, b.records[limb].lines)
    lines = data.decode().split("\n")
    cells = lines[3].split(",")
    cells[1] = "x"  # FR_hip_q_rad of the second row (line 4): the RF limb's record
    (tmp_path / "bad.csv").write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]))
    t = read_any(tmp_path / "bad.csv")
    assert t.report.skipped_by_reason["malformed_number"] == 1 and t.report.examples["malformed_number"] == [4]
    assert len(t.records[Limb.RF]) == 4 and len(t.records[Limb.LF]) == 5
    np.testing.assert_allclose(t.records[Limb.LF].values, np.round(v[:, 1, :], 3), atol=1e-4)
    with pytest.raises(ParseError, match=r"bad\.csv:4: 'x' is not a number"):
        parse_log_bytes((tmp_path / "bad.csv").read_bytes(), source="bad.csv")


def test_spec_checks_its_fault():
    with pytest.raises(SimulationError):
        A1TrialSpec(0, 0, limb=Limb.RF)
    with pytest.raises(SimulationError):
        A1TrialSpec(0, 0, limb=Limb.RF, fault=FaultKind.WEAK)


# --- each fault kind, as physics says ----------------------------------------------------

BASE = dict(seed=7, gait_s=2.5, stand_before_s=0.5, stand_after_s=0.3, speed_mps=0.35, clean=True)


@pytest.fixture(scope="module")
def runs():
    """One short clean trial per fault kind on RF (whole trial), and an intact one."""
    out = {"intact": run_a1_trial(A1TrialSpec(0, **BASE))}
    for kind, joint in ((FaultKind.LOCKED, "thigh"), (FaultKind.WEAK, "calf"), (FaultKind.LOST, None),
                        (FaultKind.LOWER, None)):
        out[kind.value] = run_a1_trial(A1TrialSpec(0, limb=Limb.RF, fault=kind, fault_joint=joint,
                                                   weak_scale=0.35, **BASE))
    return out


def _gait(run, limb: Limb, channel: str) -> np.ndarray:
    g = run.trial.grid()
    t = g.time_s
    s = run.spec
    m = (t >= s.stand_before_s + 0.5) & (t < s.stand_before_s + s.gait_s)
    return g.values[m, g.limb_index(limb), g.channel_index(channel)]


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def test_intact_trot_moves_every_joint(runs):
    r = runs["intact"]
    assert r.upright
    for j in ("thigh", "calf"):
        assert _rms(_gait(r, Limb.RF, f"{j}_dq_radps")) > 1.0
    assert 2.5 < r.gait_frequency_hz < 3.1  # the trot's period is 0.36 s


def test_locked_joint_stops_moving_while_its_motor_pushes(runs):
    r, ok = runs["locked"], runs["intact"]
    q = _gait(r, Limb.RF, "thigh_q_rad")
    assert np.ptp(q) < 0.01  # seized at one angle
    assert _rms(_gait(r, Limb.RF, "thigh_dq_radps")) < 0.05  # velocity is sensor noise (0.02 rad/s)
    assert _rms(_gait(ok, Limb.RF, "thigh_dq_radps")) > 1.0
    # its servo sees a growing error: the current is larger than in the intact trot
    assert _rms(_gait(r, Limb.RF, "thigh_current_A")) > 2 * _rms(_gait(ok, Limb.RF, "thigh_current_A"))
    # the other joints of the leg still move
    assert _rms(_gait(r, Limb.RF, "calf_dq_radps")) > 0.5


def test_weak_motor_torque_saturates_at_its_limit(runs):
    r, ok = runs["weak"], runs["intact"]
    limit = 0.35 * mot.TORQUE_LIMIT_NM
    tau = np.abs(_gait(r, Limb.RF, "calf_tau_Nm"))
    margin = 4 * 0.08 * mot.A1_MOTOR.joint_torque_per_amp + 0.3  # current noise and offset, as effort
    assert tau.max() <= limit + margin
    assert np.mean(tau > limit - margin) > 0.02  # it sits at the limit, not below it
    assert np.abs(_gait(ok, Limb.RF, "calf_tau_Nm")).max() > limit + margin  # the healthy motor goes beyond


def test_weak_ground_truth_counts_the_clipped_gait_time(runs):
    """``weak_limited_s`` is the gait time at which the weak limit clips; a limit that never clips leaves the
    log byte for byte as an intact motor's (the same trial with the limit at 100 %), so it is invisible."""
    r = runs["weak"]
    assert r.weak_fault_s == pytest.approx(r.spec.gait_s, abs=1e-3)
    assert 0.0 < r.weak_limited_s < r.weak_fault_s
    assert runs["intact"].weak_limited_s is None and runs["locked"].weak_fault_s is None
    walk = A1TrialSpec(0, limb=Limb.LF, fault=FaultKind.WEAK, fault_joint="calf", weak_scale=0.9,
                       **{**BASE, "speed_mps": 0.2, "gait": Gait.WALK})
    never = run_a1_trial(walk)
    assert never.weak_limited_s == 0.0 and never.weak_fault_s > 0.0
    assert never.csv == run_a1_trial(dataclasses.replace(walk, weak_scale=1.0)).csv
    assert r.csv != run_a1_trial(dataclasses.replace(r.spec, weak_scale=1.0)).csv


def test_lost_limb_motors_carry_no_load(runs):
    r, ok = runs["lost"], runs["intact"]
    for j in ("thigh", "calf"):
        assert _rms(_gait(r, Limb.RF, f"{j}_tau_Nm")) < 0.25 * _rms(_gait(ok, Limb.RF, f"{j}_tau_Nm"))
    assert r.spec.tripod  # the controller knows: tripod gait


def test_lower_leg_gone_unloads_the_knee(runs):
    r = runs["lower"]
    assert _rms(_gait(r, Limb.RF, "calf_tau_Nm")) < 0.25 * _rms(_gait(runs["intact"], Limb.RF, "calf_tau_Nm"))
    # The thigh link stays, but the A1's thigh mass sits ~3 cm from its joint: tucked, it needs
    # a few tenths of a N·m, as little as a lost leg's. What tells lower from lost is measured
    # (the confusion matrix), not assumed here.
    assert _rms(_gait(r, Limb.RF, "thigh_tau_Nm")) < 0.25 * _rms(_gait(runs["intact"], Limb.RF, "thigh_tau_Nm"))


@pytest.mark.parametrize("kind", [None, FaultKind.LOWER, FaultKind.LOST])
def test_a_gone_calf_takes_the_knee_stop_with_it(kind):
    # The URDF's knee limit (-0.916 rad) is the calf's stop against the thigh: an intact knee pushed
    # to straighten stays at it; with the calf gone (lower leg or whole leg) the motor turns past it.
    import pybullet as p

    from limbwatch.sim.a1.gait import GaitParams, stand_pose
    from limbwatch.sim.a1.robot import JOINT_LIMITS_RAD, A1Robot

    cid = p.connect(p.DIRECT)
    try:
        robot = A1Robot(p, cid, friction=0.8, stand_q=stand_pose(GaitParams()))
        p.resetBasePositionAndOrientation(robot.body, (0, 0, 1.0), (0, 0, 0, 1), physicsClientId=cid)
        p.createConstraint(robot.body, -1, -1, -1, p.JOINT_FIXED, (0, 0, 0), (0, 0, 0), (0, 0, 1.0),
                           physicsClientId=cid)  # held in the air: no ground contact
        if kind is not None:
            robot.apply_fault(Limb.RF, kind)
        tau = np.zeros(12)
        tau[2] = 2.0  # FR knee: towards straight
        for _ in range(400):
            robot.apply_torques(tau)
            robot.step()
        q, _ = robot.joint_state()
    finally:
        p.disconnect(cid)
    stop = JOINT_LIMITS_RAD["calf"][1]
    if kind is None:
        assert q[2] == pytest.approx(stop, abs=0.02)
    else:
        assert q[2] > stop + 0.5
    assert q[5] < stop + 0.02  # the other knees keep their stop (FL)


def test_midrun_lock_is_at_the_angle_of_the_moment():
    spec = A1TrialSpec(0, limb=Limb.LF, fault=FaultKind.LOCKED, fault_joint="calf", fault_time_s=1.0,
                       **{**BASE, "gait_s": 2.0})
    r = run_a1_trial(spec)
    g = r.trial.grid()
    t_ms = g.t0_ms + 1000 * g.time_s
    dq = g.values[:, g.limb_index(Limb.LF), g.channel_index("calf_dq_radps")]
    before = (t_ms > spec.fault_time_ms - 800) & (t_ms < spec.fault_time_ms)
    after = (t_ms > spec.fault_time_ms + 20) & (t_ms < spec.fault_time_ms + 800)
    assert _rms(dq[before]) > 0.5
    assert _rms(dq[after]) < 0.05


def test_the_cpg_family_walks_the_a1_and_knows_of_no_fault():
    """The second controller family (issue 28): the open-loop CPG trot moves the A1 forward upright at its own
    frequency; with a leg lost for the whole trial it keeps trotting (no tripod gait: it knows of no fault)."""
    spec = A1TrialSpec(0, controller="cpg", cpg_freq_hz=2.4, cpg_thigh_amp_rad=0.15, **{**BASE, "gait_s": 4.0})
    r = run_a1_trial(spec)
    assert r.upright and r.forward_speed_mps > 0.33 * spec.speed_cmd_mps
    assert r.gait_frequency_hz == pytest.approx(2.4, abs=0.3)
    lost = dataclasses.replace(spec, limb=Limb.RF, fault=FaultKind.LOST)
    assert not lost.tripod and dataclasses.replace(lost, controller="closed").tripod
    with pytest.raises(SimulationError, match="controller"):
        dataclasses.replace(spec, controller="mpc")


def test_the_pool_preset_runs_both_families_and_both_gaits():
    from limbwatch.sim.a1.dataset import a1_preset_specs

    specs = a1_preset_specs("pool", seed=0)
    assert len(specs) == 16 + 4 * 4 * 4 + 4 * 8
    closed = [s for s in specs if s.controller == "closed"]
    assert {s.controller for s in specs} == {"closed", "cpg"} and {s.gait.value for s in closed} == {"trot", "walk"}
    # the closed-loop presets are as they were (the CPG's draws come last)
    quick = a1_preset_specs("quick", seed=0)
    assert all(s.controller == "closed" for s in quick)


# --- determinism ---------------------------------------------------------------------------


def test_same_seed_same_bytes_other_seed_other_bytes():
    spec = A1TrialSpec(3, seed=1, gait_s=1.0, stand_before_s=0.3, stand_after_s=0.2)
    a, b = run_a1_trial(spec).csv, run_a1_trial(spec).csv
    assert a == b
    assert run_a1_trial(dataclasses.replace(spec, seed=2)).csv != a


# --- the dataset and the CLI ---------------------------------------------------------------


def test_tiny_preset_same_bytes_whatever_the_jobs(tmp_path, capsys):
    from limbwatch.cli import main

    a = tmp_path / "a"
    assert main(["simulate", "--robot", "a1", "--preset", "tiny", "--seed", "2", "--out", str(a),
                 "--no-progress"]) == 0
    assert "check intact_upright: 1.0 -> ok" in capsys.readouterr().out
    from limbwatch.sim.a1.dataset import simulate_a1_dataset

    b = simulate_a1_dataset(tmp_path / "b", preset="tiny", seed=2, jobs=2)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "timing.json")
    assert len(files) == 5  # 3 CSVs, manifest, validation
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    rows = (a / "manifest.csv").read_text().splitlines()
    assert rows[0].endswith(",fault,fault_joint,gait,robot,weak_limited_s,controller,engine")
    assert all(r.endswith(",closed,pybullet") for r in rows[1:])
    assert any(",locked," in r for r in rows) and any(",lost," in r for r in rows)


def test_a_minitaur_preset_is_a_simulation_error_for_the_a1(tmp_path, capsys):
    from limbwatch.cli import main

    assert main(["simulate", "--robot", "a1", "--preset", "closed-loop", "--out", str(tmp_path / "x")]) == 4
    assert "not 'closed-loop'" in capsys.readouterr().err
