"""Coverage-guided fuzzing (atheris, libFuzzer) of every in-process entry point that reads a log.

    python tests/fuzz/fuzz_logs.py CORPUS_DIR -max_total_time=60 -artifact_prefix=OUT/

Each input goes through the oracle of ``tests/fuzzing.py``: the batch reader (fast and slow
path) against the stream's line parser, ``Trial.grid()``, the ``inspect`` row; with
``LIMBWATCH_FUZZ_MODEL=MODEL_DIR`` also ``diagnose``, the monitor, and the monitor-vs-batch verdict oracle
(on a clean capture the monitor ends on ``diagnose``'s verdict). A failed check or any
exception other than the clear errors the oracle allows (a NumPy RuntimeWarning too) is a crash: libFuzzer writes the
input to ``OUT/crash-*`` and exits non-zero. ``tests/test_fuzz.py`` runs this for a bounded
time in the suite; ``make fuzz`` runs it longer.
"""

from __future__ import annotations

import os
import sys
import tempfile
import warnings
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests/: the oracle

import limbwatch.diagnose  # noqa: E402,F401  (numba kernels: imported before, not instrumented)

with atheris.instrument_imports(include=["limbwatch"]):
    import limbwatch.inspect  # noqa: F401
    import limbwatch.logs  # noqa: F401
    import limbwatch.stream.monitor  # noqa: F401
    import limbwatch.trial  # noqa: F401

import fuzzing  # noqa: E402

_TMP = Path(tempfile.mkdtemp(prefix="limbwatch-fuzz-"))
_DIAGNOSER = None
if os.environ.get("LIMBWATCH_FUZZ_MODEL"):
    from limbwatch.workflow.model import read_diagnoser

    _DIAGNOSER = read_diagnoser(Path(os.environ["LIMBWATCH_FUZZ_MODEL"]))


_REACHED = {"diagnosed": 0, "agreed": 0}


def test_one_input(data: bytes) -> None:
    agreed = fuzzing.check_all(data, tmp=_TMP, diagnoser=_DIAGNOSER)
    if _DIAGNOSER is not None:  # how many inputs reached diagnose + the monitor, and the verdict oracle
        _REACHED["diagnosed"] += 1
        _REACHED["agreed"] += bool(agreed)
        n = _REACHED["diagnosed"]
        if n & (n - 1) == 0:  # at 1, 2, 4, 8, ...: libFuzzer's exit skips atexit
            print(f"limbwatch-fuzz: diagnosed {n} inputs, monitor = batch on {_REACHED['agreed']} clean ones",
                  file=sys.stderr, flush=True)


if __name__ == "__main__":
    warnings.simplefilter("error", RuntimeWarning)  # a user would see it on stderr: a failure too
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
