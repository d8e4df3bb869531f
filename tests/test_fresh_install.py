"""A fresh virtual environment with limbwatch's wheel and only its core dependencies: the gait log is read,
and every optional feature asked for names the extra that installs it (exit 2, one line, no traceback).

Real, not mocked: the wheel is built from this checkout (``pip wheel``) and installed by pip into a new
``python -m venv``; the core dependencies (and theirs, the closure of ``limbwatch``'s requirements without
extras) are the shared environment's own installed distributions made visible through one ``.pth`` file,
not a copy (installing numpy, scipy, numba and pyarrow afresh takes minutes; ``pip check`` in the new
environment confirms they satisfy the wheel's requirements). Nothing of an extra is visible there: the test
checks that ``rosbags``, ``pybullet``, ``torch``, ``onnx`` and ``serial`` do not import.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: The test's own environment without PYTHONPATH: pip must see the new venv only, not this checkout's src.
_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
EXTRAS_MODULES = ("rosbags", "mcap", "pybullet", "torch", "onnx", "onnxruntime", "serial", "ray")


def _name(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def core_closure() -> list[metadata.Distribution]:
    """The installed distributions limbwatch's core needs: its requirements without an extra, and theirs."""
    todo = [_name(r) for r in (metadata.requires("limbwatch") or []) if "extra ==" not in r]
    seen: dict[str, metadata.Distribution] = {}
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        dist = metadata.distribution(n)
        seen[n] = dist
        for r in dist.requires or []:
            marker = r.partition(";")[2]
            if "extra ==" in marker:
                continue
            if marker.strip():  # platform markers: keep those that hold here
                from packaging.markers import Marker

                if not Marker(marker).evaluate():
                    continue
            todo.append(_name(r))
    return list(seen.values())


def _link_core(site: Path) -> None:
    """Each core distribution's top-level files (packages, modules, .dist-info, .libs) linked into ``site``."""
    site.mkdir(parents=True)
    for dist in core_closure():
        base = Path(dist.locate_file(""))
        tops = {Path(str(f)).parts[0] for f in dist.files or [] if not str(f).startswith("..")}
        for top in tops:
            src = base / top
            if src.exists() and not (site / top).exists() and top != "__pycache__":
                (site / top).symlink_to(src)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fresh")
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--wheel-dir", str(wheels), str(ROOT)], check=True, timeout=300, cwd=root, env=_ENV)
    (wheel,) = wheels.glob("limbwatch-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    _link_core(root / "core")
    (site / "limbwatch-core-deps.pth").write_text(str(root / "core") + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                    "--no-index", str(wheel)], check=True, timeout=300, env=_ENV)
    return venv


def _run(venv: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(venv.parent), "LIMBWATCH_CACHE_DIR":
           str(venv.parent / "cache")}
    return subprocess.run([str(venv / "bin" / args[0]), *args[1:]], capture_output=True, text=True, env=env,
                          timeout=300, cwd=cwd or venv.parent)


def test_the_wheel_installs_with_core_dependencies_only(fresh):
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(fresh / "bin" / "python"), "check"],
                       capture_output=True, text=True, timeout=120, env=_ENV)
    assert r.returncode == 0, r.stdout + r.stderr  # the core closure satisfies the wheel's requirements
    code = ("import importlib.metadata as m, importlib.util as u, limbwatch\n"
            "print(limbwatch.__file__)\n"
            "print(sorted(str(f) for f in m.distribution('limbwatch').files))\n"
            f"print([n for n in {EXTRAS_MODULES!r} if u.find_spec(n) is not None])")
    r = _run(fresh, "python", "-c", code)
    assert r.returncode == 0, r.stderr
    where, files, extras = r.stdout.splitlines()
    assert where.startswith(str(fresh))  # the installed wheel, not this checkout
    for must in ("limbwatch/py.typed", "limbwatch/data/sample_trial.txt", "limbwatch/profiles/minitaur.toml"):
        assert must in files, must
    assert re.search(r"limbwatch-[^/']*\.dist-info/(licenses/)?LICENSE", files)
    assert extras == "[]", extras  # no optional dependency is importable


def test_inspect_reads_a_gait_log_and_each_extra_is_named(fresh, tmp_path, tiny_model):
    sample = next((fresh / "lib").glob("python3*/site-packages/limbwatch/data/sample_trial.txt"))
    # the gait log the wheel ships is read; a bag (an MCAP file, told by its magic bytes) and a rosbag2 folder
    # give the [ros] hint: exit 2, one line each, no traceback, the gait log still summarised
    mcap = tmp_path / "trial.log"
    mcap.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 5\n")
    r = _run(fresh, "limbwatch", "inspect", str(sample), str(mcap), str(bag), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    rows = json.loads(r.stdout)
    assert rows[0]["file"] == str(sample) and rows[0]["records"] == 6021 and "error" not in rows[0]
    assert [("error" in row) for row in rows] == [False, True, True]
    assert r.stderr.count("pip install 'limbwatch[ros]'") == 2, r.stderr

    checks = [
        (["simulate", "--preset", "tiny", "--out", str(tmp_path / "sim")], "sim"),
        (["export", str(tiny_model), "--onnx", str(tmp_path / "m.onnx")], "onnx"),
        (["monitor", str(tiny_model), "--port", "/dev/ttyNOPE"], "serial"),
    ]
    for argv, extra in checks:
        r = _run(fresh, "limbwatch", *argv)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2, (argv, r.returncode, r.stderr)
        assert "Traceback" not in r.stderr and f"pip install 'limbwatch[{extra}]'" in r.stderr, (argv, r.stderr)
        assert lines == [ln for ln in lines if ln.startswith("limbwatch: error: ")] and len(lines) == 1, lines
    assert not (tmp_path / "sim").exists() and not (tmp_path / "m.onnx").exists()
