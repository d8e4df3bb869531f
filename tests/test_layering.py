"""The layering, read from the code's own imports (top-level and inside functions alike).

    core  <  sim, detect  <  diagnose (+ diagnostics)  <  stream  <  workflow  <  the entry points

Each layer imports only itself and the layers listed as below it: ``detect`` never imports
``diagnose``, ``stream``, ``sim`` or ``workflow``; ``diagnose`` never ``stream``, ``sim`` or
``workflow``; ``sim`` none of ``detect``, ``diagnose``, ``stream``, ``workflow``; ``stream``
never ``sim`` or ``workflow``; nothing below imports ``workflow``; the core modules import no
package. The entry points are the package itself (``limbwatch/__init__.py``, whose public names
load lazily), ``limbwatch.cli`` and ``limbwatch.__main__``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src" / "limbwatch"

CORE_MODULES = {"errors", "limbs", "trial", "logs", "readers", "cache", "dataset", "splits", "motion", "verdict",
                "fsutil", "profiles", "bags", "bagcols", "jointcsv", "configio", "seeding", "inspect", "progress"}
#: Top-level modules that belong to a package's layer (``diagnostics`` writes the Diagnoser's verdicts
#: as DiagnosticArray messages: the diagnose layer, used by ``stream`` and the ``diagnose`` command).
MODULE_LAYER = {"diagnostics": "diagnose"}
ENTRY = {"limbwatch", "limbwatch.cli", "limbwatch.__main__"}
#: Layer -> the layers it may import (itself included).
ALLOWED = {
    "core": {"core"},
    "sim": {"core", "sim"},
    "detect": {"core", "detect"},
    "diagnose": {"core", "detect", "diagnose"},
    "stream": {"core", "detect", "diagnose", "stream"},
    "workflow": {"core", "sim", "detect", "diagnose", "stream", "workflow"},
    "entry": {"core", "sim", "detect", "diagnose", "stream", "workflow", "entry"},
}


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> str:
    """The layer of a ``limbwatch...`` module name; a KeyError for a module no layer holds."""
    if module in ENTRY:
        return "entry"
    part = module.split(".")[1]
    if part in {"sim", "detect", "diagnose", "stream", "workflow"}:
        return part
    if part in MODULE_LAYER:
        return MODULE_LAYER[part]
    if part in CORE_MODULES:
        return "core"
    raise KeyError(module)


def _lazy_names() -> dict[str, str]:
    """``limbwatch/__init__.py``'s public names that load on first use (PEP 562): name -> module."""
    tree = ast.parse((SRC / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in targets):
                return ast.literal_eval(node.value)
    return {}


def imports_of(source: str, module: str, *, is_package: bool = False, lazy: dict[str, str] | None = None):
    """Every ``limbwatch`` module that ``source`` (the module ``module``) imports, with its line: ``import``
    and ``from`` statements anywhere (top level, functions, methods, ``if`` blocks) and
    ``importlib.import_module`` / ``__import__`` of a constant name."""
    lazy = _lazy_names() if lazy is None else lazy
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "limbwatch":  # `from limbwatch import X`: a submodule, a lazy name, or the root's own
                for a in node.names:
                    name = lazy.get(a.name) or (f"limbwatch.{a.name}" if _is_submodule(a.name) else "limbwatch")
                    found.append((name, node.lineno))
            else:
                found.append((target, node.lineno))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__"):
                found.append((node.args[0].value, node.lineno))
    return [(m, line) for m, line in found if m == "limbwatch" or m.startswith("limbwatch.")]


def _is_submodule(name: str) -> bool:
    return (SRC / f"{name}.py").is_file() or (SRC / name / "__init__.py").is_file()


def _target_layer(target: str) -> str:
    if target == "limbwatch":  # the root's own names (__version__, Limb, Condition, LimbwatchError)
        return "core"
    return layer_of(target)


def violations(source: str, module: str, *, is_package: bool = False, lazy: dict[str, str] | None = None) -> list[str]:
    """The imports of ``source`` that go up (or sideways) out of its layer."""
    own = layer_of(module)
    out = []
    for target, line in imports_of(source, module, is_package=is_package, lazy=lazy):
        there = _target_layer(target)
        if there not in ALLOWED[own]:
            out.append(f"{module}:{line}: the {own} layer imports {target} ({there})")
    return out


MODULES = sorted(SRC.rglob("*.py"))


def test_every_module_has_a_layer():
    unknown = []
    for path in MODULES:
        try:
            layer_of(module_name(path))
        except KeyError:
            unknown.append(module_name(path))
    assert not unknown, f"modules with no layer (add them to CORE_MODULES or MODULE_LAYER): {unknown}"


def test_no_module_imports_upward():
    lazy = _lazy_names()
    assert lazy, "limbwatch/__init__.py lists its lazily imported public names in _LAZY"
    bad = []
    for path in MODULES:
        bad += violations(path.read_text(encoding="utf-8"), module_name(path),
                          is_package=path.name == "__init__.py", lazy=lazy)
    assert not bad, "upward imports:\n" + "\n".join(bad)


@pytest.mark.parametrize("module, source, ok", [
    ("limbwatch.detect.base", "def f():\n    from limbwatch.diagnose import Diagnoser\n", False),
    ("limbwatch.detect.base", "import limbwatch.workflow.model\n", False),
    ("limbwatch.detect.base", "from limbwatch import Model\n", False),  # a lazy public name of the top
    ("limbwatch.detect.base", "from limbwatch import __version__\n", True),
    ("limbwatch.detect.base", "from ..diagnose import diagnoser\n", False),  # relative
    ("limbwatch.diagnose.diagnoser", "class A:\n    def m(self):\n        import limbwatch.stream.monitor\n", False),
    ("limbwatch.diagnose.diagnoser", "from limbwatch.detect.base import Detector\n", True),
    ("limbwatch.sim.engine", "from limbwatch.detect.features import trial_features\n", False),
    ("limbwatch.stream.monitor", "if True:\n    from limbwatch.sim import run_trial\n", False),
    ("limbwatch.stream.monitor", "from limbwatch.diagnostics import Snapshot\n", True),
    ("limbwatch.logs", "import importlib\nimportlib.import_module('limbwatch.detect.base')\n", False),
    ("limbwatch.logs", "__import__('limbwatch.stream.cli')\n", False),
    ("limbwatch.workflow.model", "from limbwatch.cli import main\n", False),
    ("limbwatch.workflow.model", "from limbwatch.stream.monitor import Monitor\nimport limbwatch.sim\n", True),
])
def test_the_check_sees_every_kind_of_import(module, source, ok):
    lazy = {"Model": "limbwatch.workflow.model"}
    assert (violations(source, module, lazy=lazy) == []) is ok
