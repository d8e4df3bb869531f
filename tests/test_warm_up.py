"""The monitor compiles the Diagnoser's kernels before the first tick (``Diagnoser.warm_up``), and the
warm-up leaves no trace: the assessments of a stream are the same with and without it.

Without it, Numba compiles each kernel on its first call: on a fresh install a live stream stalled
~4 s at its first ticks of motion (measured: a quick trial streamed in 3.9 s cold against 0.2 s)."""

from __future__ import annotations

import subprocess
import sys

from limbwatch.logs import read_log
from limbwatch.workflow.model import Model


def _ticks(path):
    return list(read_log(path).grid().ticks())


def _stream(diag, ticks):
    diag.reset()
    return [(a.verdict, round(a.confidence, 12)) for a in (diag.update_one(tk) for tk in ticks)]


def test_warm_up_leaves_the_stream_unchanged(default_model, quick_dataset):
    ticks = _ticks(quick_dataset / "LF" / "trial_005.txt")
    cold = Model.load(default_model).diagnoser
    warm = Model.load(default_model).diagnoser
    warm.warm_up()
    a, b = _stream(cold, ticks), _stream(warm, ticks)
    assert a == b
    assert any(v.value != "N" for v, _ in a)  # the stream does leave N: the comparison means something


def test_monitor_construction_compiles_every_kernel_the_stream_uses(default_model):
    code = f"""
import limbwatch as lw
from limbwatch.detect.models import _forest_kernels as FK
from limbwatch.diagnose import _kernels as K
from limbwatch.stream import ManualClock, Monitor
m = lw.Model.load({str(default_model)!r})
d = m.diagnoser
from limbwatch.diagnose import arbiter as A0
assert not any(k.signatures for k in (K.tick_inputs, K.gate_raw, K.tick_z, K.learned_step, K.fused_forest_tick,
                                     FK.level_stacked_scores, A0.arbiter_tick))
Monitor(d, clock=ManualClock())
if getattr(d, "arbiter_", None) is not None:  # the evidence arbiter: the separate calls and its own tick
    from limbwatch.diagnose import arbiter as A, evidence_diagnoser as ED
    used = [K.tick_inputs, K.gate_raw, K.tick_z, A.arbiter_tick, ED._evidence_sums]
elif d.detector.name == "iforest" and d.detection_ == "learned":  # the rules' default: one call a tick
    used = [K.fused_forest_tick]
else:
    used = [K.tick_inputs, K.gate_raw, K.tick_z] + ([K.learned_step] if d.detection_ == "learned" else [])
missing = [k.__name__ for k in used if not k.signatures]
assert not missing, missing
print("ok", d.detection_, type(d).__name__)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")
