"""The alarm and the limb without fault labels (``DiagnoserConfig(intact_alarm="robot_window")``, issue 27).

Read from the :class:`~.sources.robot_window.RobotWindowSource` (fitted on intact trials only):

* **alarm**: ``confirm_windows`` judged windows in a row whose robot ratio ``r0`` is above 1 (the whole robot's
  window statistics further from intact motion than any intact window the covariance did not see); windows the
  gate leaves out do not break the run (the reference's rule);
* **limb**: from the alarm's window on, each abnormal window's per-limb ratios ``r_j`` (each limb's distance over
  its own intact maximum). The limb with the largest ratio is named when that ratio is above 1 (the limb is
  further from its own intact motion than any intact window) and at least ``separation`` times the second
  largest; until then the verdict is ``unknown`` (an alarm whose limb cannot be told), and it stays so when no
  window within ``name_within_windows`` of the alarm names one. A name holds until :meth:`reset` (a lost limb
  does not come back). Chosen on the development pools (Aliengo, B2, Minitaur seeds 20-22, not reported): the
  largest ratio at the alarm was the right limb 70 of 75 times, but a wrong one 5 times with the runner-up
  within x1.8; with ``separation`` 2 and 12 windows (3 s) 59 were named, 0 wrong;
* **confidence**: the named limb's share ``r_j / sum_k r_k`` at the naming window. Without a fault label nothing
  can calibrate it as a probability (no trial says which limb a share of 0.7 was right for): it is reported as
  the share it is, and documented so (``docs/diagnosis.md``).
* **hard evidence first**: while the controller says it runs a tripod without X, the verdict is X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.limbs import ARRAY_ORDER
from limbwatch.verdict import Verdict

_LIMB_VERDICT = tuple(Verdict.of(lb) for lb in ARRAY_ORDER)
NAMED_UNKNOWN = -2
NOT_NAMED = -1


@dataclass(frozen=True)
class IntactArbiterConfig:
    confirm_windows: int = 2
    separation: float = 2.0
    name_within_windows: int = 12
    told_confidence: float = 0.99

    def __post_init__(self) -> None:
        if self.confirm_windows < 1 or self.name_within_windows < 1:
            raise ValueError("confirm_windows and name_within_windows must be >= 1")
        if not self.separation >= 1:
            raise ValueError("separation must be >= 1")


class IntactState:
    """One stream's decision state: the source's window, the run of abnormal windows, the alarm and its name."""

    __slots__ = ("src", "run", "named", "conf", "p", "seen", "stump", "r", "k", "since", "alpha")

    def __init__(self, src_state):
        self.src = src_state
        self.run = 0
        self.named = NOT_NAMED
        self.conf = 0.0
        self.p = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        self.seen = False
        self.stump = None
        self.r = np.zeros(5)
        self.k = 0  # batch: the tick index
        self.since = 0  # judged windows since the alarm
        self.alpha = None  # the Diagnoser's EWMA weights (its per-limb evidence summary, not the verdict)

    @property
    def alarmed(self) -> bool:
        return self.named != NOT_NAMED

    def rearm(self) -> None:
        self.run = 0
        self.named = NOT_NAMED
        self.conf = 0.0
        self.since = 0


def limb_shares(r: np.ndarray) -> np.ndarray:
    """(4,) the share of each limb's ratio (``r`` (5,): r0 then r_j); zeros when no limb has a ratio."""
    rl = np.maximum(np.asarray(r[1:], dtype=np.float64), 0.0)
    s = rl.sum()
    return rl / s if s > 0 else np.zeros(4)


def name_limb(r: np.ndarray, separation: float) -> tuple[int, float]:
    """(limb code or ``NAMED_UNKNOWN``, the top limb's share) from one window's ratios (see the module doc)."""
    rl = np.asarray(r[1:], dtype=np.float64)
    o = np.argsort(rl)[::-1]
    j = int(o[0])
    share = float(limb_shares(r)[j])
    if rl[j] > 1.0 and rl[j] >= separation * max(float(rl[o[1]]), 0.0):
        return j, share
    return NAMED_UNKNOWN, share


def intact_tick(st: IntactState, judged: bool, ratio: np.ndarray, cfg: IntactArbiterConfig) -> None:
    """Advance the decision by one tick (``judged``: the source judged a window, its ``ratio`` (5,))."""
    if not judged:
        return
    st.seen = True
    st.r[:] = ratio
    p = limb_shares(ratio)
    r0 = float(ratio[0])
    # the posterior-like summary the trace shows: N's weight falls as the robot's ratio rises past 1
    pn = 1.0 / (1.0 + max(r0, 0.0))
    st.p[0] = pn
    st.p[1:] = (1.0 - pn) * p
    if st.named >= 0:
        return
    if st.named == NAMED_UNKNOWN:  # alarmed, no limb told yet: later abnormal windows may tell it
        st.since += 1
        if st.since < cfg.name_within_windows and r0 > 1.0:
            j, share = name_limb(ratio, cfg.separation)
            st.conf = share
            if j >= 0:
                st.named = j
        return
    st.run = st.run + 1 if r0 > 1.0 else 0
    if st.run >= cfg.confirm_windows:
        st.named, st.conf = name_limb(ratio, cfg.separation)
        st.since = 0


def intact_verdict(st: IntactState, present_share_ok: bool, cfg: IntactArbiterConfig) -> tuple[Verdict, float]:
    """The verdict and its confidence after the tick."""
    if st.stump is not None:
        return Verdict.of(st.stump), cfg.told_confidence
    if st.named >= 0:
        return _LIMB_VERDICT[st.named], st.conf
    if st.named == NAMED_UNKNOWN:
        return Verdict.UNKNOWN, st.conf
    if not present_share_ok:
        return Verdict.UNKNOWN, 0.0
    if not st.seen:
        return Verdict.N, 0.5
    return Verdict.N, float(st.p[0])


__all__ = ["IntactArbiterConfig", "IntactState", "intact_tick", "intact_verdict", "limb_shares", "name_limb"]
