"""A robot pool: a folder of per-robot datasets, for the leave-one-robot-out protocol (issue 28).

Layout (docs/generalisation.md, "The robot pool")::

    POOL/
      minitaur/   manifest.csv, the trials (and a profile.toml for joint logs)
      a1/         manifest.csv, ...
      aliengo/    manifest.csv, profile.toml, the bags

A pool is a folder with no ``manifest.csv`` of its own whose subfolders with a ``manifest.csv`` are
the robots' datasets (a subfolder without one is ignored). Each trial gets three columns when its
manifest does not set them (a manifest's own value wins):

* ``robot``: the subfolder's name (a manifest's ``robot`` column is *not* used: the folder is the unit
  held out, so two folders of one robot model are two robots);
* ``controller``: the manifest's ``controller`` column, else ``closed`` (this project's closed-loop gait
  controllers: the Minitaur's pronk and the A1's trot and walk; the MuJoCo robots' manifests name theirs,
  ``closed`` or ``cpg``);
* ``engine``: the manifest's ``engine`` column, else ``pybullet``.

Trial names become ``<robot>/<name>`` so that names are unique across the pool. The *layout* of a trial
(:func:`layout`) is its limbs and channel names: a model fitted on one layout can only judge the same.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from limbwatch.dataset import MANIFEST, Dataset, TrialInfo, load_dataset
from limbwatch.errors import DatasetError

DEFAULT_CONTROLLER = "closed"
DEFAULT_ENGINE = "pybullet"
#: The meta column of the unit the protocol's choice folds run within (robot, or robot/controller).
CELL = "pool_cell"


def is_pool(folder: str | Path) -> bool:
    """True for a folder without ``manifest.csv`` holding at least one subfolder with one."""
    folder = Path(folder)
    return (folder.is_dir() and not (folder / MANIFEST).is_file()
            and any((p / MANIFEST).is_file() for p in folder.iterdir() if p.is_dir()))


def robots_of(folder: str | Path) -> list[Path]:
    """The robots' dataset folders of a pool, by name."""
    folder = Path(folder)
    return sorted((p for p in folder.iterdir() if p.is_dir() and (p / MANIFEST).is_file()), key=lambda p: p.name)


def pool_info(info: TrialInfo, robot: str) -> TrialInfo:
    """``info`` with the pool's columns (module doc) and its name prefixed by the robot."""
    meta = dict(info.meta)
    meta["robot"] = robot
    meta["controller"] = (meta.get("controller") or "").strip() or DEFAULT_CONTROLLER
    meta["engine"] = (meta.get("engine") or "").strip() or DEFAULT_ENGINE
    return dataclasses.replace(info, trial_id=f"{robot}/{info.name}", meta=meta)


def load_pool(folder: str | Path, *, robots: list[str] | None = None) -> Dataset:
    """One :class:`Dataset` of every robot's trials (the pool's columns set; see the module doc)."""
    folder = Path(folder)
    subs = robots_of(folder)
    if robots is not None:
        missing = sorted(set(robots) - {p.name for p in subs})
        if missing:
            raise DatasetError(f"no robot dataset {missing} in the pool (it has {[p.name for p in subs]})",
                               path=folder)
        subs = [p for p in subs if p.name in robots]
    if not subs:
        raise DatasetError("not a robot pool: no subfolder with a manifest.csv", path=folder)
    infos: list[TrialInfo] = []
    cache = None
    for sub in subs:
        ds = load_dataset(sub)
        cache = cache or ds.cache
        infos += [pool_info(i, sub.name) for i in ds.infos]
    return Dataset(root=folder.resolve(), infos=infos, has_manifest=True, cache=cache)


def layout(f) -> tuple:
    """(limbs, channel names) of a trial's features: the models of one layout judge only that layout."""
    g = f.grid
    return tuple(lb.name for lb in g.limbs), tuple(c.name for c in g.channels)


__all__ = ["CELL", "DEFAULT_CONTROLLER", "DEFAULT_ENGINE", "is_pool", "layout", "load_pool", "pool_info", "robots_of"]
