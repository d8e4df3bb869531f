"""The staged response and the isolation lock of :class:`GaitSwitcher` (issue 14), on scripted verdicts.

A fake controller records what it is told; ticks carry motor currents and extensions in
which, from the loss on, the lost leg (no load, no ground) draws little current and stays
extended, or every leg its share. What is checked: caution at the
first alarm (before the limb is known), the tripod only once the verdict holds with
confidence and the leg's own current agrees (a wrong isolation folds no working leg),
at most one switch unless the evidence for another limb is overwhelming and sustained,
and the switch count.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.workflow.closed_loop import GaitSwitcher, SwitchPolicy
from limbwatch.verdict import Gait, Tick, Verdict

DT = 1000.0 / 60.0


class Control:
    def __init__(self):
        self.tripedal: list[Limb | None] = []
        self.speed_scale: list[float] = []

    def set_tripedal(self, limb):
        self.tripedal.append(limb)

    def set_speed_scale(self, scale):
        self.speed_scale.append(scale)


def tick(k: int, unloaded: Limb | None = None, lost_at: int = 0) -> Tick:
    """A tick with 20 A per motor and 0.20 m of extension on every limb; from tick ``lost_at`` on, ``unloaded``
    draws 3 A and stays at 0.30 m (a leg that carries nothing and meets no ground)."""
    v = np.zeros((4, 4))
    v[:, 0] = 0.20
    v[:, 2:] = 20.0
    if unloaded is not None and k >= lost_at:
        v[ARRAY_ORDER.index(unloaded), 2:] = 3.0
        v[ARRAY_ORDER.index(unloaded), 0] = 0.30
    return Tick(1000.0 + k * DT, v, np.ones(4, dtype=bool), tuple(ARRAY_ORDER))


def post(limb: Limb, p: float = 0.9) -> np.ndarray:
    out = np.full(4, (1.0 - p) / 3.0)
    out[limb.code] = p
    return out


#: Ticks of intact motion first: the switcher's own-signal check compares each leg with its own recent past.
LEAD = SwitchPolicy().own_window_ticks + SwitchPolicy().own_baseline_ticks


def run(sw: GaitSwitcher, script, unloaded: Limb | None, lost_at: int = LEAD) -> list[int]:
    """``script``: (verdict, confidence, posteriors) per tick; the ticks at which the gait was switched."""
    at = []
    for k, (v, c, p) in enumerate(script):
        if sw.observe(v, 1000.0 + k * DT, confidence=c, posteriors=p, tick=tick(k, unloaded, lost_at)):
            at.append(k)
    return at


def test_caution_first_then_the_tripod_once_the_verdict_holds_and_the_leg_agrees():
    pol = SwitchPolicy(hold_ms=100.0, caution_speed_scale=0.5)
    c = Control()
    sw = GaitSwitcher(c, policy=pol)
    hold = int(np.ceil(pol.hold_ms / DT))
    script = ([(Verdict.N, 1.0, None)] * LEAD + [(Verdict.UNKNOWN, 0.4, None)] * 3
              + [(Verdict.RB, 0.9, post(Limb.RB))] * (hold + 5))
    at = run(sw, script, unloaded=Limb.RB)
    assert c.speed_scale == [pol.caution_speed_scale]  # once, at the first alarm (unknown: limb not known)
    assert sw.caution_ms == pytest.approx(1000.0 + LEAD * DT)
    assert at == [LEAD + 3 + hold] and c.tripedal == [Limb.RB]  # after the hold, not at the first RB verdict
    assert sw.gait is Gait.TRIPOD_NO_RB and sw.switches == 1


def test_a_confident_verdict_for_a_working_leg_folds_nothing():
    c = Control()
    sw = GaitSwitcher(c, policy=SwitchPolicy(caution_speed_scale=0.5))
    # the verdict names LF with high confidence, but LF carries its share (RB is the unloaded one)
    at = run(sw, [(Verdict.N, 1.0, None)] * LEAD + [(Verdict.LF, 0.99, post(Limb.LF))] * 60, unloaded=Limb.RB)
    assert at == [] and c.tripedal == [] and sw.gait is Gait.PRONK
    assert sw.blocked["own_signals"] > 0
    assert c.speed_scale == [0.5]  # the caution step is taken all the same: it folds no leg
    # the same verdict with LF unloaded switches
    c2 = Control()
    sw2 = GaitSwitcher(c2, policy=SwitchPolicy())
    assert run(sw2, [(Verdict.N, 1.0, None)] * LEAD + [(Verdict.LF, 0.99, post(Limb.LF))] * 60,
               unloaded=Limb.LF) and c2.tripedal == [Limb.LF]


def test_the_diagonal_partner_a_loss_unloads_is_not_folded():
    """Losing LF unloads RB too (the body rolls onto the other diagonal), but RB still touches down: a verdict
    for RB does not fold it; one for LF (unloaded and extended) does."""
    def diag_tick(k):
        t = tick(k, Limb.LF, LEAD)
        if k >= LEAD:
            t.values[ARRAY_ORDER.index(Limb.RB), 2:] = 3.0  # unloaded as much, extension as the others
        return t

    for named, switched in ((Verdict.RB, []), (Verdict.LF, [Limb.LF])):
        c = Control()
        sw = GaitSwitcher(c, policy=SwitchPolicy())
        for k in range(LEAD + 40):
            v = Verdict.N if k < LEAD else named
            sw.observe(v, 1000.0 + k * DT, confidence=0.99, posteriors=post(named.limb), tick=diag_tick(k))
        assert c.tripedal == switched
    # without the extension check the partner would be folded: the check is what protects it
    c = Control()
    sw = GaitSwitcher(c, policy=SwitchPolicy(own_extension_m=None))
    for k in range(LEAD + 40):
        sw.observe(Verdict.N if k < LEAD else Verdict.RB, 1000.0 + k * DT, confidence=0.99,
                   posteriors=post(Limb.RB), tick=diag_tick(k))
    assert c.tripedal == [Limb.RB]


def test_a_verdict_below_the_isolation_confidence_does_not_switch():
    c = Control()
    sw = GaitSwitcher(c, policy=SwitchPolicy(min_confidence=0.8))
    assert run(sw, [(Verdict.N, 1.0, None)] * LEAD + [(Verdict.LB, 0.7, post(Limb.LB, 0.7))] * 60,
               unloaded=Limb.LB) == []
    assert sw.blocked["confidence"] > 0 and c.tripedal == []


def test_the_isolation_lock_allows_another_limb_only_on_overwhelming_sustained_evidence():
    pol = SwitchPolicy(hold_ms=0.0, own_current_ratio=None)
    need = int(np.ceil(pol.reswitch_ms / DT))
    first = [(Verdict.LF, 0.9, post(Limb.LF))] * 5
    # flipping verdicts with a modest margin (0.6 vs 0.3): the gait stays
    flips = [(Verdict.RB, 0.6, np.array([0.3, 0.05, 0.05, 0.6])), (Verdict.LF, 0.6, post(Limb.LF, 0.6))] * 60
    c = Control()
    sw = GaitSwitcher(c, policy=pol)
    run(sw, first + flips, unloaded=None)
    assert c.tripedal == [Limb.LF] and sw.switches == 1
    # overwhelming (0.95 vs 0.02) but not sustained for reswitch_ms: still one switch
    short = [(Verdict.RB, 0.95, np.array([0.02, 0.015, 0.015, 0.95]))] * (need - 2) + [(Verdict.LF, 0.9, post(Limb.LF))]
    c = Control()
    sw = GaitSwitcher(c, policy=pol)
    run(sw, first + short * 3, unloaded=None)
    assert c.tripedal == [Limb.LF]
    # overwhelming and sustained: the second switch, counted
    c = Control()
    sw = GaitSwitcher(c, policy=pol)
    at = run(sw, first + [(Verdict.RB, 0.95, np.array([0.02, 0.015, 0.015, 0.95]))] * (need + 3), unloaded=None)
    assert c.tripedal == [Limb.LF, Limb.RB] and sw.switches == 2 and at[1] - at[0] >= need


def test_the_legacy_policy_switches_at_once_on_every_new_limb():
    c = Control()
    sw = GaitSwitcher(c, policy=SwitchPolicy.legacy())
    seq = [Verdict.N, Verdict.LB, Verdict.LF, Verdict.UNKNOWN, Verdict.RB]
    for k, v in enumerate(seq):
        sw.observe(v, 1000.0 + k * DT)
    assert c.tripedal == [Limb.LB, Limb.LF, Limb.RB] and c.speed_scale == []


def test_policy_settings_are_checked():
    with pytest.raises(ValueError):
        SwitchPolicy(hold_ms=-1)
    with pytest.raises(ValueError):
        SwitchPolicy(caution_speed_scale=0.0)
    with pytest.raises(ValueError):
        dataclasses.replace(SwitchPolicy(), own_window_ticks=0)


def test_a_weak_motor_takes_the_spare_gait_and_folds_nothing():
    """The kind decides the gait (issue 13): a weak motor's verdict relieves the leg (the spare gait, once the
    verdict holds with confidence), a lost one folds it; a set of kinds holding a non-weak one takes the tripod."""
    from limbwatch.limbs import FaultKind

    class SpareControl(Control):
        def __init__(self):
            super().__init__()
            self.spared: list[Limb | None] = []

        def set_spare(self, limb):
            self.spared.append(limb)

    c = SpareControl()
    sw = GaitSwitcher(c, policy=SwitchPolicy(min_confidence=0.5))
    for k in range(LEAD + 30):
        v = Verdict.N if k < LEAD else Verdict.LB
        sw.observe(v, 1000.0 + k * DT, confidence=0.4 if k < LEAD + 10 else 0.9, posteriors=post(Limb.LB),
                   tick=tick(k), fault=(FaultKind.WEAK,))
    assert c.spared == [Limb.LB] and c.tripedal == [] and sw.gait is Gait.PRONK and sw.switches == 0
    assert sw.spare_log[0][1] is Gait.SPARE_LB and sw.blocked["confidence"] > 0
    c2 = SpareControl()
    sw2 = GaitSwitcher(c2, policy=SwitchPolicy())
    run_ticks = [(Verdict.N, 1.0, None)] * LEAD + [(Verdict.LB, 0.9, post(Limb.LB))] * 40
    for k, (v, conf, p) in enumerate(run_ticks):
        sw2.observe(v, 1000.0 + k * DT, confidence=conf, posteriors=p, tick=tick(k, Limb.LB, LEAD),
                    fault=(FaultKind.LOWER, FaultKind.WEAK))
    assert c2.tripedal == [Limb.LB] and c2.spared == []
