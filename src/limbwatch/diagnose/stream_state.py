"""One stream's state in the Diagnoser: everything :meth:`Diagnoser.reset` forgets.

The evidence (EWMAs and score sums), the sequential test's statistics (``L`` learned,
``S`` per limb for ``cusum_z``), the isolation posterior, the alarm, the presence ring,
the motion gate's ring, the isolation lock, the current verdict and the per-tick input
buffers. None of it is fitted: a fresh :class:`StreamState` per stream (or per trial in batch).
"""

from __future__ import annotations

import numpy as np

from limbwatch.diagnose.config import DEFAULT_RATE_HZ, DiagnoserConfig, DiagnoserTicks
from limbwatch.diagnose.evidence import EvidenceState
from limbwatch.diagnose.gate import MotionGate
from limbwatch.diagnose.isolation import IsolationLock
from limbwatch.verdict import Verdict


class StreamState:
    """The per-stream state of a :class:`~limbwatch.diagnose.diagnoser.Diagnoser` (see the module doc)."""

    def __init__(self, config: DiagnoserConfig, gate: MotionGate, signature=None, ticks: DiagnoserTicks | None = None):
        ticks = ticks if ticks is not None else config.ticks(DEFAULT_RATE_HZ)  # the stream's windows in ticks
        self.evidence = EvidenceState(len(config.spans_s))
        self.S = np.zeros(4)  # cusum_z: per-limb statistic
        self.L = 0.0  # learned: the CUSUM of the llr
        self.post = np.zeros(4)  # the isolation posterior after the last gated tick
        self.alarmed = False
        self.seen = False  # an active limb's evidence has been updated (the quiet rule's confidence 0.5 before)
        self.alarm_time_ms: float | None = None
        W = ticks.presence_window
        self.pres_ring = np.zeros((W, 4), dtype=np.int64)  # 1 where the limb had a record, last W ticks
        self.pres_count = np.zeros(4, dtype=np.int64)  # the ring's column sums
        self.pres_pos = 0
        self.pres_n = 0
        self.gate = gate
        self.lock = IsolationLock(ticks.confirm, config.unknown_below)
        self.verdict = Verdict.N
        self.alarms: list[int] = []  # batch with re-arming: the ticks of the alarms
        # the per-tick input buffers, sized on the first tick: values (4, C), presence, velocity
        self.vals: np.ndarray | None = None
        self.pres: np.ndarray | None = None
        self.vel: np.ndarray | None = None
        self.z: np.ndarray | None = None  # the tick's normalised scores
        self.s: np.ndarray | None = None  # the tick's scores (the one-call path)
        self.limbs: tuple | None = None  # the layout of the last tick's rows, and its limb codes
        self.codes: np.ndarray | None = None
        self.kind = None  # the fault kind since a limb was named (a kind.StreamKind, made then)
        self.gait = None  # the gait the controller says it runs (a verdict.Gait; None: not told, quadrupedal)
        self.sig = signature  # the loss signature's state (a signature.SignatureState), None without the test
        self.jsig = None  # the joint signature's state (a joint_signature.JointSignatureState), None without it
        self.ceil = None  # the current ceiling's state (a ceiling.CeilingState), None without it

    @property
    def E(self) -> np.ndarray:
        """The EWMAs of z (spans, 4)."""
        return self.evidence.E

    def rearm(self) -> None:
        """After an alarm in batch with re-arming: the statistics, the alarm and the lock start again."""
        self.S[:] = 0.0
        self.L = 0.0
        self.alarmed = False
        self.verdict = Verdict.N
        self.lock.release()
        if self.sig is not None:
            self.sig.rearm()
        if self.jsig is not None:
            self.jsig.rearm()
        if self.ceil is not None:
            self.ceil.rearm()
        arb = getattr(self, "arb", None)
        if arb is not None:  # the evidence arbiter's sequential test and lock (evidence_diagnoser)
            arb.rearm()


__all__ = ["StreamState"]
