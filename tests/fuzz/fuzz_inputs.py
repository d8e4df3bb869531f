"""Coverage-guided fuzzing (atheris, libFuzzer) of every input past the text log.

    python tests/fuzz/fuzz_inputs.py CORPUS_DIR -max_total_time=60 -artifact_prefix=OUT/

An input's first byte picks the target (a ROS 1 bag, a plain MCAP file, a rosbag2 metadata.yaml, a joint
CSV, manifest.csv, a profile TOML, a model folder's bundle.json, weights or diagnoser.json), its second
byte whether the model folder is re-sealed with a consistent hash, the rest a list of edits applied to
that target's valid seed (``tests/fuzzing_inputs.py``: the same mutations and oracle as the Hypothesis
tests). A failed check or any exception other than the clear errors the oracle allows is a crash.
"""

from __future__ import annotations

import sys
import tempfile
import warnings
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests/: the oracle

import limbwatch.diagnose  # noqa: E402,F401  (numba kernels: imported before, not instrumented)

with atheris.instrument_imports(include=["limbwatch"]):
    import limbwatch.bags  # noqa: F401
    import limbwatch.dataset  # noqa: F401
    import limbwatch.detect.bundle  # noqa: F401
    import limbwatch.jointcsv  # noqa: F401
    import limbwatch.profiles  # noqa: F401
    import limbwatch.readers  # noqa: F401
    import limbwatch.workflow.model  # noqa: F401

import fuzzing_inputs as fi  # noqa: E402

_TMP = Path(tempfile.mkdtemp(prefix="limbwatch-fuzz-inputs-"))
fi.seeds()  # written once, before fuzzing starts


def test_one_input(raw: bytes) -> None:
    target, edits, reseal = fi.edits_from_bytes(raw)
    fi.check_target(target, fi.mutate(fi.seeds()[target], edits), _TMP, reseal=reseal)


if __name__ == "__main__":
    warnings.simplefilter("error", RuntimeWarning)
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
