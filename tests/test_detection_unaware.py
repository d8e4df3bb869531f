"""Detection before the switch, whole-trial: the leg is gone from the start and the controller does not know.

The simulator's whole-trial losses run the tripedal gait with the stump folded, so a model can pass by
recognising the recovery gait's pose (issue 17). Here the quadrupedal pronk runs from the first hop with
the leg missing (``tripedal=False``, :func:`helpers.simulate_unaware_trials`), which is what the robot
does until its detector fires. The trials are simulated with seed 24; the default model is trained on
the shared `quick` data (seed 0), so none of them was seen in training, validation or calibration.

Floors, and where they come from:

* **No alarm on an intact trial**: any alarm there is a false alarm.
* **Every loss is detected** (an alarm before the trial ends): each trial is 8 s of commanded pronking
  with a leg gone, and the study's detector flags 96.86-99.89 % of damaged samples; a loss missed for
  a whole trial is not what the method claims.

Not asserted: naming the lost limb. On the retired seed 7 (five of the suite's files shared it, so it
was retired, issue 32) the default model named fewer than the 6 of 8 that a uniform guess reaches with
probability < 1 % (the floor of the mid-run test): the naming of controller-unaware losses is an open gap
of the generalisation issue, not a floor set under today's result. The robot often falls within 1-3 s of unaware pronking (``inspect``'s
time in motion), so the alarm comes late in the trial.
"""

from __future__ import annotations

import json

import pytest

from limbwatch.cli import main
from limbwatch.dataset import load_dataset
from limbwatch.limbs import Condition


@pytest.fixture(scope="module")
def unaware_heldout(tmp_path_factory):
    from helpers import simulate_unaware_trials

    return simulate_unaware_trials(tmp_path_factory.mktemp("unaware") / "data", seed=24, intact=2, per_limb=2,
                                   gait_s=8.0, jobs=2)


def test_default_model_detects_whole_trial_losses_the_controller_does_not_know_of(default_model, unaware_heldout,
                                                                                  capsys):
    infos = load_dataset(unaware_heldout).labeled()
    lost = [i for i in infos if i.condition is not Condition.N]
    intact = [i for i in infos if i.condition is Condition.N]
    assert len(lost) == 8 and len(intact) == 2 and not any(i.is_midrun for i in infos)
    capsys.readouterr()
    assert main(["diagnose", str(default_model), *(str(i.path) for i in infos), "--json"]) == 0
    out = {r["file"]: r for r in json.loads(capsys.readouterr().out)}
    for i in intact:
        r = out[str(i.path)]
        assert r["calibrated"] is True
        assert r["alarm_time_ms"] is None and r["verdict"] == "N", f"{i.path.name}: false alarm {r['verdict']}"
    for i in lost:
        r = out[str(i.path)]
        assert r["alarm_time_ms"] is not None and r["verdict"] != "N", \
            f"{i.path.name}: lost {i.condition.value} with the controller unaware, never detected"
