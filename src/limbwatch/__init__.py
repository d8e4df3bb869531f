"""limbwatch: detect a lost or damaged limb of a legged robot from its own joint sensors.

The library in a few names (imported on first use, so ``import limbwatch`` stays cheap)::

    import limbwatch as lw

    trial = lw.read_trial("trial.txt")                 # a gait log, bag, MCAP or joint CSV
    model = lw.Model.train("data/quick", seed=0)       # detector + Diagnoser on a by-trial split
    model.save("model")                                # bundle.json, weights.safetensors, diagnoser.json
    model = lw.Model.load("model")                     # every file checked
    print(model.diagnose([trial])[0].verdict)          # N, LF, RF, LB, RB or unknown
    monitor = model.stream(lw.StdinSource())           # tick by tick: monitor.run(source) yields events

See README.md, section "Library".
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from limbwatch.errors import LimbwatchError
from limbwatch.limbs import Condition, FaultKind, Limb

__version__ = "0.1.0"

#: Public name -> the module it lives in (imported when the name is first read: PEP 562).
_LAZY = {
    "Model": "limbwatch.workflow.model",
    "DEFAULT_MODEL": "limbwatch.workflow.defaults",
    "read_trial": "limbwatch.readers",
    "read_log": "limbwatch.logs",
    "load_dataset": "limbwatch.dataset",
    "Trial": "limbwatch.trial",
    "Verdict": "limbwatch.verdict",
    "Gait": "limbwatch.verdict",
    "Monitor": "limbwatch.stream.monitor",
    "ManualClock": "limbwatch.stream.clock",
    "MonotonicClock": "limbwatch.stream.clock",
    "IterSource": "limbwatch.stream.sources",
    "FollowSource": "limbwatch.stream.sources",
    "SerialSource": "limbwatch.stream.sources",
    "StdinSource": "limbwatch.stream.sources",
    "simulate_dataset": "limbwatch.sim.dataset",
    "InputError": "limbwatch.errors",
    "ParseError": "limbwatch.errors",
    "ModelError": "limbwatch.errors",
    "SimulationError": "limbwatch.errors",
    "OutputError": "limbwatch.errors",
}
#: Names that are another module's under a shorter public name.
_ALIASES = {"read_trial": "read_any"}

__all__ = ["Condition", "FaultKind", "Limb", "LimbwatchError", "__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'limbwatch' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), _ALIASES.get(name, name))
    globals()[name] = value  # the next read does not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # for type checkers and IDEs; never run
    from limbwatch.dataset import load_dataset
    from limbwatch.errors import InputError, ModelError, OutputError, ParseError, SimulationError
    from limbwatch.logs import read_log
    from limbwatch.readers import read_any as read_trial
    from limbwatch.sim.dataset import simulate_dataset
    from limbwatch.stream.clock import ManualClock, MonotonicClock
    from limbwatch.stream.monitor import Monitor
    from limbwatch.stream.sources import FollowSource, IterSource, SerialSource, StdinSource
    from limbwatch.trial import Trial
    from limbwatch.verdict import Gait, Verdict
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.workflow.model import Model
