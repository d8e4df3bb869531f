"""One exception hierarchy for limbwatch; the CLI maps it to messages and exit codes."""

from __future__ import annotations

import re
from pathlib import Path


class LimbwatchError(Exception):
    """Base class of every error limbwatch raises on purpose."""

    exit_code = 1


class InputError(LimbwatchError):
    """Bad input: a file, a line or a row that cannot be used."""

    exit_code = 2

    def __init__(self, message: str, *, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.problem = message
        where = ""
        if self.path is not None:
            where = self.path
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)


class ParseError(InputError):
    """A gait log line that does not parse (raised in strict mode), or a log with no records."""

    def __init__(self, message: str, *, path: str | Path | None = None, line: int | None = None,
                 reason: str | None = None):
        self.reason = reason
        super().__init__(message, path=path, line=line)


class DatasetError(InputError):
    """A malformed dataset folder or manifest."""


class OutputError(LimbwatchError):
    """An output that cannot be written while running (a full disk, a device gone): exit 1.

    A path that cannot be opened for writing at the start is bad usage (:class:`InputError`)."""

    def __init__(self, message: str, *, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        self.problem = message
        super().__init__((f"{self.path}: " if self.path is not None else "") + message)


class ModelError(LimbwatchError):
    """A model bundle that cannot be loaded: damaged, foreign, or of another format version."""

    exit_code = 3


#: The module a feature imports -> the PyPI distribution that provides it (where the names differ).
_DISTRIBUTION = {"serial": "pyserial", "PIL": "pillow", "mcap_ros2": "mcap-ros2-support", "pybullet_data": "pybullet",
                 "sklearn": "scikit-learn", "yaml": "pyyaml"}
#: The extra of each optional distribution, when the package's metadata cannot be read (a source checkout).
_EXTRA = {"torch": "torch", "pybullet": "sim", "pillow": "sim", "mujoco": "sim", "ray": "ray", "pyserial": "serial",
          "onnx": "onnx", "onnxruntime": "onnx", "skl2onnx": "onnx", "river": "bench", "rosbags": "ros",
          "mcap": "ros", "mcap-ros2-support": "ros", "foxglove-sdk": "foxglove", "websockets": "foxglove"}


def extra_for(module: str) -> str | None:
    """The extra of limbwatch that installs ``module`` (a top-level import name), or None."""
    top = module.split(".")[0]
    dist = _DISTRIBUTION.get(top, top).lower().replace("_", "-")
    try:
        from importlib.metadata import requires

        for req in requires("limbwatch") or ():
            name, _, marker = req.partition(";")
            name = re.split(r"[<>=!~\[ ]", name.strip(), maxsplit=1)[0].lower().replace("_", "-")
            m = re.search(r"extra\s*==\s*['\"]([^'\"]+)['\"]", marker)
            if name == dist and m:
                return m.group(1)
    except Exception:  # no metadata (a source checkout): the table below
        pass
    return _EXTRA.get(dist)


class MissingExtraError(InputError):
    """An optional feature whose dependency is not installed: the message names the extra (exit 2)."""

    def __init__(self, what: str, module: str, *, path: str | Path | None = None):
        self.module = module
        self.extra = extra_for(module)
        fix = (f"pip install 'limbwatch[{self.extra}]'" if self.extra else f"pip install {module.split('.')[0]}")
        super().__init__(f"{what} needs {module.split('.')[0]}, which is not installed: {fix}", path=path)


def require(module: str, what: str, *, path: str | Path | None = None):
    """``import module``, or a :class:`MissingExtraError` naming the extra that installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is None or not (module == exc.name or module.startswith(exc.name + ".")):
            raise  # a module missing inside the dependency: not ours to explain
        raise MissingExtraError(what, exc.name, path=path) from None


class SimulationError(LimbwatchError):
    """The simulator could not produce a trial."""

    exit_code = 4
