"""The Minitaur simulator: models, determinism, executors, the quick preset's data and validation."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from limbwatch.dataset import load_dataset
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.logs import parse_line, read_log
from limbwatch.sim import kinematics as kin
from limbwatch.sim import motor as mot


def _files(root: Path) -> dict[str, bytes]:
    """Every output file but the timing (which is not data)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "timing.json"}


# -- models (no physics) ----------------------------------------------------------------------


def test_kinematics_round_trip_and_jacobian():
    rng = np.random.default_rng(0)
    for side in (-1.0, 1.0):
        theta = rng.uniform(-0.6, 0.6, 50)
        r = rng.uniform(0.1, 0.3, 50)
        psi = kin.spread_from_extension(r)
        assert np.allclose(kin.extension_from_spread(psi), r, atol=1e-9)
        qa, qb = kin.motor_angles_from_leg(theta, psi, side)
        th2, psi2 = kin.leg_from_motor_angles(qa, qb, side)
        assert np.allclose(th2, theta) and np.allclose(psi2, psi)
        # dr/dpsi against a finite difference
        h = 1e-6
        fd = (kin.extension_from_spread(psi + h) - kin.extension_from_spread(psi - h)) / (2 * h)
        assert np.allclose(kin.extension_derivative(psi), fd, rtol=1e-4, atol=1e-7)
    # both motors at pi/2 is the leg straight down at sqrt(l2^2 - l1^2)
    th, psi = kin.leg_from_motor_angles(math.pi / 2, math.pi / 2, 1.0)
    g = kin.DEFAULT_GEOMETRY
    assert th == pytest.approx(0.0)
    assert kin.extension_from_spread(psi) == pytest.approx(math.sqrt(g.lower_link_m ** 2 - g.upper_link_m ** 2))


def test_motor_model_is_voltage_limited_and_saturates():
    p = mot.NOMINAL_MOTOR
    stall = mot.winding_current(1.0, 0.0)
    assert stall == pytest.approx(16.0 / 0.186)
    # back-EMF: no current at the no-load speed, and less current when turning with the torque
    assert mot.winding_current(1.0, p.no_load_speed_rad_s) == pytest.approx(0.0, abs=1e-9)
    assert mot.winding_current(1.0, 50.0) < stall
    # the current-torque curve: k_t * i at low current, saturating at high current
    assert mot.torque_from_current(5.0) == pytest.approx(0.5, rel=0.05)
    assert mot.torque_from_current(200.0) == pytest.approx(3.5)
    assert mot.torque_from_current(-30.0) == pytest.approx(-2.45)
    # the controller's inverse model reproduces a feasible torque at zero speed
    duty = mot.duty_for_torque(1.2, 0.0)
    _, tau = mot.motor_step(duty, 0.0)
    assert tau == pytest.approx(1.2, rel=1e-6)


def test_garbled_lines_never_read_as_records():
    from limbwatch.sim.serial import _garble

    rng = np.random.default_rng(1)
    line, nxt = "2,123456,0.1834,-0.0123,12.3400,-3.2100", "3,123457,0.1800,0.0000,1.0000,2.0000"
    assert not isinstance(parse_line(line), str)
    for _ in range(300):
        assert isinstance(parse_line(_garble(line, rng, nxt)), str)


# -- physics: determinism, executors, closed-loop hook ----------------------------------------


@pytest.fixture(scope="module")
def tiny_local(tmp_path_factory) -> Path:
    from limbwatch.sim import simulate_dataset

    return simulate_dataset(tmp_path_factory.mktemp("tiny") / "a", preset="tiny", seed=3, jobs=1)


def test_same_seed_gives_identical_files(tiny_local, tmp_path):
    from limbwatch.sim import simulate_dataset

    again = simulate_dataset(tmp_path / "b", preset="tiny", seed=3, jobs=2)
    a, b = _files(tiny_local), _files(again)
    assert set(a) == {"N/trial_000.txt", "LF/trial_001.txt", "manifest.csv", "validation.json"}
    assert a == b
    other = simulate_dataset(tmp_path / "c", preset="tiny", seed=4, jobs=1)
    assert _files(other)["N/trial_000.txt"] != a["N/trial_000.txt"]


def test_ray_executor_gives_the_same_files(tiny_local, tmp_path):
    import ray  # a declared dependency (the ray extra): CI fails, never skips, without it
    from limbwatch.sim import simulate_dataset

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = simulate_dataset(tmp_path / "ray", preset="tiny", seed=3, executor="ray")
    finally:
        ray.shutdown()
    assert _files(out) == _files(tiny_local)


def test_closed_loop_hook_sees_every_tick_and_switches_the_gait():
    import dataclasses

    from limbwatch.sim import TrialSpec, run_trial

    spec = TrialSpec(index=0, seed=0, condition=Condition.RF, fault_time_s=1.0, gait_s=3.0, stand_before_s=1.0,
                     stand_after_s=0.5, clean=True, tripedal=False)
    seen = []

    def on_tick(tick, control):
        seen.append(tick.time_ms)
        assert tick.values.shape == (4, 4) and tick.limbs == ARRAY_ORDER
        if control.lost_limb_assumed is None and tick.time_ms >= spec.fault_time_ms + 300:
            control.set_tripedal(Limb.RF)

    run = run_trial(spec, on_tick=on_tick)
    assert len(run.switches) == 1 and run.switches[0][1] is Limb.RF
    # the callback sees the physically simulated ticks, at 60 Hz
    assert np.allclose(np.diff(seen), 1000 / 60, atol=0.01)
    assert len(seen) >= int((spec.gait_s + 1.0) * 60)
    # the mid-run fault time is on the log's clock, inside the trial
    t = run.trial
    assert t.t0_ms < spec.fault_time_ms < t.t0_ms + 1000 * t.duration_s
    assert dataclasses.asdict(spec)["tripedal"] is False


@pytest.mark.parametrize("pose, lo, hi", [("stow", 0.10, 0.14), ("touchdown", 0.19, 0.21)])
def test_the_tripedal_gait_holds_the_lost_legs_motors_as_configured(pose, lo, hi, tmp_path):
    """The lost leg's extension sits where ``--lost-leg`` puts it; the three legs keep pronking."""
    from limbwatch.cli import main
    from limbwatch.motion import in_motion

    out = tmp_path / pose
    assert main(["simulate", "--preset", "tiny", "--seed", "3", "--out", str(out), "--clean",
                 "--no-progress", "--lost-leg", pose]) == 0
    report = json.loads((out / "validation.json").read_text())
    assert report["lost_leg"] == pose and report["conditions"]["LF"]["upright_share"] == 1.0
    grid = read_log(out / "LF" / "trial_001.txt").grid()
    moving = in_motion(grid)
    ext = grid.values[moving, :, 0]
    j = ARRAY_ORDER.index(Limb.LF)
    assert lo < np.median(ext[:, j]) < hi, np.median(ext[:, j])
    others = np.delete(ext, j, axis=1)
    assert np.ptp(others, axis=0).min() > 0.02  # the three others still bounce
    intact = read_log(out / "N" / "trial_000.txt").grid()
    lo_i, hi_i = np.percentile(intact.values[in_motion(intact), j, 0], [1, 99])
    if pose == "stow":  # folded below what an intact leg reaches in motion
        assert np.median(ext[:, j]) < lo_i
    else:  # the intact legs' flight pose: inside their range
        assert lo_i < np.median(ext[:, j]) < hi_i


def test_an_unknown_lost_leg_pose_is_refused(tmp_path):
    from limbwatch.errors import SimulationError
    from limbwatch.sim import simulate_dataset

    with pytest.raises(SimulationError, match="lost-leg pose 'tucked'"):
        simulate_dataset(tmp_path / "x", preset="tiny", lost_leg="tucked")
    assert not (tmp_path / "x").exists()


# -- the quick preset -------------------------------------------------------------------------


def _manifest(root: Path) -> list[dict]:
    with open(root / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_quick_preset_plan_has_every_kind_of_trial():
    """The preset's plan (its specs; the physics is not needed to read it): at least five intact trials and three
    whole-trial losses per limb, one mid-run loss of each limb, both stepping policies."""
    from limbwatch.sim.dataset import preset_specs

    specs = preset_specs("quick", seed=0, clean=True)
    counts = {c: sum(1 for s in specs if s.condition is c and s.fault_time_ms is None) for c in Condition}
    assert counts[Condition.N] >= 5 and all(counts[c] >= 3 for c in Condition if c is not Condition.N)
    assert sorted(s.condition.name for s in specs if s.fault_time_ms is not None) == sorted(["LF", "RF", "LB", "RB"])
    assert {s.policy_label for s in specs} == {"fixed", "raibert"}


def test_quick_preset_clean_loads_with_zero_skipped_lines(quick_dataset_clean):
    """The clean trials of every kind (conftest: intact under both policies, each limb's whole-trial loss, two
    mid-run losses) read with no line skipped, at 60 Hz, with no tick missing."""
    from limbwatch.sim.dataset import preset_specs

    ds = load_dataset(quick_dataset_clean, cache=False)
    rows = _manifest(quick_dataset_clean)
    plan = {s.index: s for s in preset_specs("quick", seed=0, clean=True)}
    written = [plan[int(r["trial"])] for r in rows]
    assert {s.condition for s in written} == set(Condition) and {s.policy_label for s in written} == {"fixed", "raibert"}
    assert sum(s.fault_time_ms is not None for s in written) >= 2
    for info in ds:
        trial = ds.load(info)
        assert trial.report.skipped == 0, (info.path, trial.report.skipped_by_reason)
        assert trial.rate_hz() == pytest.approx(60.0, rel=1e-3)
        assert trial.limbs == ARRAY_ORDER
        grid = trial.grid()
        assert grid.missing == 0
        assert trial.duration_s >= 12.0
        if info.fault_time_ms is not None:
            assert trial.t0_ms < info.fault_time_ms < trial.t0_ms + 1000 * trial.duration_s


def test_quick_preset_reports_serial_artefacts(quick_dataset):
    ds = load_dataset(quick_dataset, cache=False)
    garbled = gaps = 0
    for info in ds:
        trial = ds.load(info)
        rep = trial.report.skipped_by_reason
        assert rep["truncated"] == 2, (info.path, rep)  # the partial first and last line
        assert rep["text"] >= 3  # the boot banner
        garbled += rep["malformed_number"] + rep["field_count"] + rep["text"] - 3
        gaps += trial.grid().missing
    assert garbled > 0 and gaps > 0


def test_quick_preset_signals_are_physical(quick_dataset_clean):
    ds = load_dataset(quick_dataset_clean, cache=False)
    rows = {r["file"]: r for r in _manifest(quick_dataset_clean)}
    for info in ds:
        grid = ds.load(info).grid()
        pos = grid.values[:, :, 0]
        cur = grid.values[:, :, 2:]
        assert np.abs(cur).max() < 16.0 / 0.186 + 1.0  # never beyond the stall current
        row = rows[info.path.relative_to(quick_dataset_clean).as_posix()]
        if row["condition"] == "N":
            # an intact pronk neither folds a leg nor stretches it to the singularity
            assert 0.10 < pos.min() and pos.max() < 0.30, (info.path, pos.min(), pos.max())
            assert np.abs(grid.values[:, :, 1]).max() > 0.5  # the legs do move
        if row["condition"] != "N" and not row["fault_time_ms"]:
            # the lost limb's motors run nearly unloaded: far less current than the limbs that carry the robot
            j = ARRAY_ORDER.index(Limb.parse(row["condition"]))
            rms = np.sqrt(np.mean(cur ** 2, axis=(0, 2)))
            others = np.delete(rms, j)
            assert rms[j] < 0.5 * np.median(others), (info.path, rms)


def _hop_frequency_from_log(path: Path) -> float:
    """The dominant frequency (Hz) of the legs' mean extension over the trial's longest stretch of motion,
    measured from the written log alone (not from the engine's own touchdown count)."""
    from limbwatch.detect.features import trial_features

    f = trial_features(read_log(path))
    edges = np.flatnonzero(np.diff(np.r_[0, f.motion.astype(int), 0]))
    starts, stops = edges[::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    seg = f.grid.values[starts[k]:stops[k], :, 0]
    ext = np.array([np.mean(r[np.isfinite(r)]) if np.isfinite(r).any() else np.nan for r in seg])
    ext = np.where(np.isfinite(ext), ext, np.nanmean(ext)) - np.nanmean(ext)
    n = 8 * len(ext)  # zero-padded: 1/8 of the FFT's natural bin width
    spec = np.abs(np.fft.rfft(ext * np.hanning(len(ext)), n))
    freq = np.fft.rfftfreq(n, 1.0 / f.grid.rate_hz)
    band = freq > 0.5
    return float(freq[band][np.argmax(spec[band])])


def test_quick_validation_agrees_with_the_logs(quick_dataset):
    """validation.json is checked against values it does not compute itself (it was a self-grade with
    thresholds copied from the code): the hop frequency measured here from each intact trial's log (the
    dominant frequency of the legs' extension while pronking) agrees with the engine's touchdown count in
    validation.json to within 0.2 Hz (12 s of gait: the count's resolution is 1/12 Hz, the spectrum's
    about 1/10 Hz; their sum, rounded up). The intact robot never falls on flat ground. Each summary figure is the mean of its
    per-trial rows."""
    report = json.loads((quick_dataset / "validation.json").read_text())
    rows = [t for t in report["trials"] if t["condition"] == "N" and not t["midrun"]]
    assert len(rows) == 5 and all(t["upright"] for t in rows)
    for t in rows:
        path = quick_dataset / f"N/trial_{t['index']:03d}.txt"
        measured = _hop_frequency_from_log(path)
        assert abs(measured - t["hop_frequency_hz"]) <= 0.2, (path, measured, t["hop_frequency_hz"])
    per = report["conditions"]
    assert per["N"]["hop_frequency_hz_mean"] == pytest.approx(np.mean([t["hop_frequency_hz"] for t in rows]),
                                                             abs=1e-3)
    assert per["N"]["upright_share"] == pytest.approx(np.mean([t["upright"] for t in rows]))


def test_quick_files_follow_the_log_format(quick_dataset_clean):
    """A clean file, checked line by line against the input contract (shared/spec/gait-log-format.md) by a
    parser written here from the spec, not by the code that wrote it (it was compared with the writer's own
    output): an optional header starting with ``limb``, then records of six comma-separated fields (limb
    0-3, time_ms, four finite numbers), time non-decreasing per limb, one record per limb per tick, 60 Hz;
    and the reader keeps every record."""
    path = next(iter(sorted((quick_dataset_clean / "N").glob("*.txt"))))
    lines = path.read_text().splitlines()
    if lines[0].startswith("limb"):
        lines = lines[1:]
    times: dict[int, list[float]] = {j: [] for j in range(4)}
    for ln in lines:
        fields = ln.split(",")
        assert len(fields) == 6, ln
        limb = int(fields[0])
        assert 0 <= limb <= 3, ln
        nums = [float(x) for x in fields[1:]]
        assert all(math.isfinite(x) for x in nums), ln
        times[limb].append(nums[0])
    for j, t in times.items():
        assert np.all(np.diff(t) >= 0), j
    assert len({len(t) for t in times.values()}) == 1  # one record per limb per tick
    period = np.median(np.diff(times[0]))
    assert 1000 / 60 - 1 <= period <= 1000 / 60 + 1
    assert read_log(path).report.records_kept == len(lines)
