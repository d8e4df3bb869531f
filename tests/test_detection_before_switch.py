"""Detection before the switch: mid-run losses under the quadrupedal gait, on trials the model never saw.

In the simulator's whole-trial losses the controller already runs the tripedal gait and
folds the stump, so a detector can pass by recognising the recovery gait's pose. In a
mid-run loss the quadrupedal controller keeps pronking after the limb is gone (no
switch: ``tripedal=False`` for mid-run trials in ``limbwatch.sim.engine``), so what the
model sees after the fault is the loss itself. The trials (``midrun_heldout``,
conftest) are simulated with another seed than the `quick` data the default model is
trained on.

Floors, and where they come from:

* **No alarm before the fault**, on any trial: an alarm there is a false alarm.
* **Every loss is detected** (an alarm after the fault, before the trial ends): each
  trial has 3-5 s of pronking without the limb (180-340 samples) and the study's
  detector flags 96.86-99.89 % of damaged samples, so a loss missed for the whole of
  that time is not what the method claims.
* **The lost limb is named** on at least ``k`` of the ``n`` trials, ``k`` the smallest
  count that a guess (one of four limbs, uniformly) reaches with probability < 1 %
  (for n = 8: k = 6).

Not required: the per-sample own-limb ROC-AUC. The default model's per-limb scores are near
chance on their own on mid-run losses (measured on the retired seed 7, not on these trials); the
verdict comes from the Diagnoser's classifier reading all four limbs together (losing one limb
disturbs the other three).
"""

from __future__ import annotations

import json
import math

from limbwatch.cli import main
from limbwatch.dataset import load_dataset
from limbwatch.verdict import Verdict


def guess_floor(n: int, p: float = 0.25, alpha: float = 0.01) -> int:
    """The smallest k with P(Binomial(n, p) >= k) < alpha."""
    for k in range(n + 1):
        if sum(math.comb(n, j) * p ** j * (1 - p) ** (n - j) for j in range(k, n + 1)) < alpha:
            return k
    return n + 1


def test_guess_floor():
    assert guess_floor(8) == 6 and guess_floor(4) == 4 and guess_floor(5, p=0.2) == 4


def test_default_model_detects_midrun_losses_before_any_switch(default_model, midrun_heldout, capsys):
    ds = load_dataset(midrun_heldout)
    infos = ds.labeled()
    assert len(infos) == 8 and all(i.is_midrun and i.condition.limb is not None for i in infos)
    capsys.readouterr()
    assert main(["diagnose", str(default_model), *(str(i.path) for i in infos), "--json"]) == 0
    out = {r["file"]: r for r in json.loads(capsys.readouterr().out)}
    named = 0
    for i in infos:
        r = out[str(i.path)]
        assert r["calibrated"] is True
        assert r["alarm_time_ms"] is not None, f"{i.path.name}: lost {i.condition.value}, never detected"
        assert r["alarm_time_ms"] >= i.fault_time_ms, f"{i.path.name}: alarm before the fault"
        named += r["verdict"] == Verdict.of(i.condition).value
    assert named >= guess_floor(len(infos)), f"named the lost limb on {named} of {len(infos)} trials"
