"""Does the spare gait help a Minitaur with a weak motor? (issue 13)

The same weak-motor trials (drawn as the ``faults`` preset draws its whole-trial weak faults: one motor of
one leg at 30-50 % of its current rating, from the start) run twice: with the plain pronk (the controller
does not know) and with the spare gait for the weak leg (``TrialSpec.spare``: the quadrupedal pronk with a
reduced load share on it, ``GaitParams.spare_load_share``). Reported per controller: the upright share,
the speed against the command, the distance, the weak motor's RMS current and the share of the gait's
steps at which it sits at its limit (the driver clipping it), and the spared leg's RMS current. Also, as
the gait's cost, the intact robot with and without the spare gait.

    PYTHONPATH=src python benchmarks/bench_spare_gait.py --trials 8 --gait-s 12 --jobs 2 [--json out.json]

Not a speed benchmark: a measurement, run by hand (docs/simulator.md quotes it).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb
from limbwatch.sim.dataset import LOST_CONDITIONS, FaultPreset, fault_specs
from limbwatch.sim.engine import TrialSpec, run_trial, weak_current_limits


def weak_trials(n: int, gait_s: float, seed: int) -> list[TrialSpec]:
    """``n`` whole-trial weak-motor specs (the limbs in turn), drawn as a fault-kind preset draws them."""
    per_limb = -(-n // len(LOST_CONDITIONS))
    pr = FaultPreset("spare-bench", intact=0, per_limb_kind=per_limb, midrun_per_kind=0, gait_s=(gait_s, gait_s),
                     kinds=(FaultKind.WEAK,))
    specs = fault_specs(pr, seed=seed, clean=True)
    by_limb = [[s for s in specs if s.condition is c] for c in LOST_CONDITIONS]
    return [by_limb[k % 4][k // 4] for k in range(n)]


def measure(spec: TrialSpec, leg: Limb) -> dict:
    """One run: what the comparison reads, ``leg`` the weak (or, intact, the spared) leg."""
    j = ARRAY_ORDER.index(leg)
    m = spec.fault_motor_index
    limit = weak_current_limits(spec)[m] if m is not None else None
    acc = {"n": 0, "at_limit": 0, "weak_sq": 0.0, "yaw": [], "pos": []}
    n_gait = int(round(spec.gait_s / spec.physics.dt_s))

    def on_step(k, robot, ctl, body, q, dq, current):
        if 0 <= k < n_gait:
            if k % 10 == 0:
                acc["yaw"].append(body.yaw_rad)
            if m is not None:
                acc["n"] += 1
                acc["weak_sq"] += float(current[m] ** 2)
                acc["at_limit"] += int(abs(current[m]) >= limit - 1e-9)

    run = run_trial(spec, on_step=on_step)
    out = {"index": spec.index, "limb": leg.name, "motor": spec.fault_motor or "",
           "weak_scale": spec.weak_scale if m is not None else None, "spare": spec.spare is not None,
           "upright": run.upright, "speed_ratio": run.forward_speed_mps / spec.speed_mps,
           "distance_m": run.distance_m,
           "leg_rms_a": float(run.rms_current_a[j]), "others_rms_a": float(np.mean(np.delete(run.rms_current_a, j))),
           # How far the heading turned over the gait (rad, unwrapped): a gait that curves covers less ground.
           "yaw_change_rad": float(abs(np.unwrap(acc["yaw"])[-1] - acc["yaw"][0])) if acc["yaw"] else 0.0}
    if m is not None and acc["n"]:
        out["weak_rms_a"] = float(np.sqrt(acc["weak_sq"] / acc["n"]))
        out["weak_at_limit_share"] = acc["at_limit"] / acc["n"]
    return out


def _table(rows: list[dict]) -> dict:
    up = [r for r in rows if r["upright"]]
    agg = {"trials": len(rows), "upright_share": len(up) / len(rows),
           "speed_ratio_mean": float(np.mean([r["speed_ratio"] for r in up])) if up else None,
           "distance_m_mean": float(np.mean([r["distance_m"] for r in rows])),
           "leg_rms_a_mean": float(np.mean([r["leg_rms_a"] for r in rows])),
           "others_rms_a_mean": float(np.mean([r["others_rms_a"] for r in rows])),
           "yaw_change_rad_mean": float(np.mean([r["yaw_change_rad"] for r in rows]))}
    if all("weak_rms_a" in r for r in rows):
        agg["weak_rms_a_mean"] = float(np.mean([r["weak_rms_a"] for r in rows]))
        agg["weak_at_limit_share_mean"] = float(np.mean([r["weak_at_limit_share"] for r in rows]))
    return agg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--gait-s", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--unbalanced", action="store_true",
                    help="the spared leg alone gives up load (GaitParams.spare_balanced off)")
    ap.add_argument("--share", type=float, default=None, help="GaitParams.spare_load_share (default the gait's)")
    args = ap.parse_args(argv)
    weak = weak_trials(args.trials, args.gait_s, args.seed)
    gp = weak[0].gait
    if args.unbalanced or args.share is not None:
        gp = replace(gp, spare_balanced=not args.unbalanced,
                     spare_load_share=gp.spare_load_share if args.share is None else args.share)
        weak = [replace(s, gait=gp) for s in weak]
    intact = [replace(s, condition=Condition.N, fault=None, fault_motor=None) for s in weak[:4]]
    runs = ([*weak, *(replace(s, spare=s.condition.limb) for s in weak)]
            + [replace(s, spare=w.condition.limb) for s, w in zip(intact, weak[:4], strict=True)] + intact)
    legs = [s.condition.limb for s in weak] * 2 + [s.condition.limb for s in weak[:4]] * 2
    res = _run_all(runs, legs, args.jobs)
    n = len(weak)
    plain, spare = res[:n], res[n:2 * n]
    intact_spare, intact_plain = res[2 * n:2 * n + len(intact)], res[2 * n + len(intact):]
    report = {"settings": vars(args), "weak_plain": _table(plain), "weak_spare": _table(spare),
              "intact_plain": _table(intact_plain), "intact_spare": _table(intact_spare),
              "trials": {"weak_plain": plain, "weak_spare": spare, "intact_plain": intact_plain,
                         "intact_spare": intact_spare}}
    for name in ("weak_plain", "weak_spare", "intact_plain", "intact_spare"):
        t = report[name]
        extra = (f" weak motor RMS {t['weak_rms_a_mean']:.1f} A, at its limit {t['weak_at_limit_share_mean']:.3f}"
                 if "weak_rms_a_mean" in t else "")
        print(f"{name:<13} n={t['trials']:>2} upright {t['upright_share']:.2f} v/v_cmd "
              f"{t['speed_ratio_mean'] if t['speed_ratio_mean'] is None else round(t['speed_ratio_mean'], 3)} "
              f"distance {t['distance_m_mean']:.2f} m, (spared) leg RMS {t['leg_rms_a_mean']:.1f} A, "
              f"others {t['others_rms_a_mean']:.1f} A, heading turned {t['yaw_change_rad_mean']:.2f} rad{extra}")
    for p, s in zip(plain, spare, strict=True):
        print(f"  trial {p['index']:>3} {p['limb']} {p['motor']:<5} x{p['weak_scale']:.2f}: plain up={int(p['upright'])} "
              f"v/v={p['speed_ratio']:.2f} d={p['distance_m']:.2f} at-limit={p['weak_at_limit_share']:.3f} | spare "
              f"up={int(s['upright'])} v/v={s['speed_ratio']:.2f} d={s['distance_m']:.2f} "
              f"at-limit={s['weak_at_limit_share']:.3f} yaw {p['yaw_change_rad']:.2f}/{s['yaw_change_rad']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return 0


def _run_all(specs: list[TrialSpec], legs: list[Limb], jobs: int) -> list[dict]:
    if jobs <= 1:
        return [measure(s, leg) for s, leg in zip(specs, legs, strict=True)]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
        return list(ex.map(measure, specs, legs))


if __name__ == "__main__":
    raise SystemExit(main())
