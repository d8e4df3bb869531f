"""Datasets: a folder of trial files, labelled by ``manifest.csv`` or by parent folder names."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from limbwatch.errors import DatasetError
from limbwatch.fsutil import atomic_write_text
from limbwatch.limbs import Condition
from limbwatch.trial import Trial

MANIFEST = "manifest.csv"
MANIFEST_COLUMNS = ("file", "condition", "trial", "speed_mps", "distance_m", "policy", "fault_time_ms")
LOG_SUFFIXES = (".txt", ".log", ".csv", ".tsv", ".dat", ".mcap", ".db3", ".bag")


def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


@dataclass(frozen=True)
class TrialInfo:
    """What a dataset says of one trial file (not its records)."""

    path: Path
    condition: Condition | None  # None: unlabeled
    fault_time_ms: float | None = None  # set for a mid-run fault: intact before it
    trial_id: str = ""
    meta: Mapping[str, str] = field(default_factory=dict, compare=False)
    row: int | None = None  # line of the manifest, when it came from one

    @property
    def name(self) -> str:
        return self.trial_id or self.path.stem

    @property
    def is_labeled(self) -> bool:
        return self.condition is not None

    @property
    def is_midrun(self) -> bool:
        return self.fault_time_ms is not None

    @property
    def stratum(self) -> str:
        """The group a stratified split keeps in proportion: condition, and mid-run or not."""
        c = "unlabeled" if self.condition is None else self.condition.value
        return f"{c}/midrun" if self.is_midrun else c


@dataclass
class Dataset:
    """A labelled (or partly unlabeled) set of trials; the records load lazily, through the cache."""

    root: Path
    infos: list[TrialInfo]
    has_manifest: bool = False
    cache: object | None = None  # a limbwatch.cache.TrialCache, or None for no cache
    _memo: dict[Path, Trial] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.infos)

    def __iter__(self) -> Iterator[TrialInfo]:
        return iter(self.infos)

    def labeled(self) -> list[TrialInfo]:
        return [i for i in self.infos if i.is_labeled]

    def load(self, info: TrialInfo) -> Trial:
        """The records of one trial (parsed once, then from memory or the Parquet cache).

        Bags go through the Parquet cache too (issue 29); joint CSVs are read (:func:`limbwatch.readers.read_any`)."""
        if info.path not in self._memo:
            from limbwatch.readers import check_options, read_any, sniff

            kind = sniff(info.path)
            check_options(info.path, kind)
            if kind != "text":
                self._memo[info.path] = read_any(info.path, cache=self.cache)
            elif self.cache is not None:
                self._memo[info.path] = self.cache.read(info.path)  # type: ignore[attr-defined]
            else:
                from limbwatch.logs import read_log

                self._memo[info.path] = read_log(info.path)
        return self._memo[info.path]

    def load_all(self, infos: Iterable[TrialInfo] | None = None) -> list[Trial]:
        """The records of many trials at once (one pack read from the cache when it has them)."""
        todo = list(self.infos if infos is None else infos)
        from limbwatch.readers import is_joint_log

        missing = [i for i in todo if i.path not in self._memo and not is_joint_log(i.path)]
        if missing and self.cache is not None:
            for info, trial in zip(missing, self.cache.read_many([i.path for i in missing]), strict=True):  # type: ignore[attr-defined]
                self._memo[info.path] = trial
        return [self.load(i) for i in todo]

    def trials(self, infos: Iterable[TrialInfo] | None = None) -> Iterator[tuple[TrialInfo, Trial]]:
        for info in self.infos if infos is None else infos:
            yield info, self.load(info)


def _parse_optional_float(text: str, what: str, path: Path, row: int) -> float | None:
    t = text.strip()
    if not t:
        return None
    try:
        v = float(t)
    except ValueError:
        raise DatasetError(f"row {row}: {what} {t!r} is not a number", path=path, line=row) from None
    if not math.isfinite(v):
        raise DatasetError(f"row {row}: {what} {t!r} is not finite", path=path, line=row)
    return v


def read_manifest(path: str | Path) -> list[TrialInfo]:
    """Parse ``manifest.csv``. Errors name the manifest, the row (its line) and the problem."""
    path = Path(path)
    root = path.parent
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise DatasetError("manifest is not UTF-8 text", path=path) from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise DatasetError("manifest is empty (it needs a header: file,condition,...)", path=path,
                           line=1) from None
    cols = [h.strip() for h in header]
    for required in ("file", "condition"):
        if required not in cols:
            raise DatasetError(f"manifest header lacks the column {required!r} (has {cols})",
                               path=path, line=1)
    idx = {c: i for i, c in enumerate(cols)}
    infos: list[TrialInfo] = []
    seen: dict[Path, int] = {}
    for row_values in reader:
        row = reader.line_num
        if not any(v.strip() for v in row_values):
            continue
        if len(row_values) != len(cols):
            raise DatasetError(f"row {row}: {len(row_values)} fields, the header has {len(cols)}",
                               path=path, line=row)
        get = {c: row_values[i].strip() for c, i in idx.items()}
        fname = get["file"]
        if not fname:
            raise DatasetError(f"row {row}: empty file name", path=path, line=row)
        fpath = (root / fname).resolve()
        if fpath in seen:
            raise DatasetError(f"row {row}: duplicate row for {fname!r} (first at row {seen[fpath]})",
                               path=path, line=row)
        seen[fpath] = row
        if not (fpath.is_file() or _is_bag_dir(fpath)):
            raise DatasetError(f"row {row}: file {fname!r} does not exist", path=path, line=row)
        cond_text = get["condition"]
        if cond_text == "":
            condition = None
        else:
            try:
                condition = Condition.parse(cond_text)
            except ValueError:
                raise DatasetError(
                    f"row {row}: unknown condition {cond_text!r} (expected N, LF, RF, LB or RB)",
                    path=path, line=row) from None
        fault = _parse_optional_float(get.get("fault_time_ms", ""), "fault_time_ms", path, row)
        if fault is not None and (condition is None or condition.is_intact):
            raise DatasetError(f"row {row}: fault_time_ms is set but the condition is {cond_text or 'empty'}",
                               path=path, line=row)
        limited = _parse_optional_float(get.get("weak_limited_s", ""), "weak_limited_s", path, row)
        if limited is not None and limited < 0:
            raise DatasetError(f"row {row}: weak_limited_s {limited} is negative", path=path, line=row)
        meta = {c: get[c] for c in cols if c not in ("file", "condition", "trial", "fault_time_ms")}
        infos.append(TrialInfo(path=fpath, condition=condition, fault_time_ms=fault,
                               trial_id=get.get("trial", ""), meta=meta, row=row))
    return infos


def condition_of_folder(name: str) -> Condition | None:
    """The condition a folder name stands for (``N``, ``LF``, ...), or ``None``."""
    key = name.strip().upper()
    return Condition[key] if key in Condition.__members__ else None


def discover_logs(folder: Path) -> list[Path]:
    """The trial files below ``folder`` (sorted), without a manifest or hidden files.

    A rosbag2 folder (with ``metadata.yaml``) is one trial; the files inside it are not."""
    out = []
    bag_dirs: list[Path] = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if any(b in p.parents for b in bag_dirs):
            continue
        if _is_bag_dir(p):
            bag_dirs.append(p)
            out.append(p.resolve())
        elif p.is_file() and p.suffix.lower() in LOG_SUFFIXES and p.name != MANIFEST:
            out.append(p.resolve())
    return out


def load_dataset(folder: str | Path, *, cache: bool | str | Path = True) -> Dataset:
    """A dataset folder: ``manifest.csv`` when there is one, else labels from parent folder names.

    ``cache``: ``True`` for the default Parquet cache, a folder for another one, ``False`` for none.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError("not a folder", path=folder)
    manifest = folder / MANIFEST
    if manifest.is_file():
        infos = read_manifest(manifest)
        has_manifest = True
    else:
        infos = [TrialInfo(path=p, condition=condition_of_folder(p.parent.name)) for p in discover_logs(folder)]
        has_manifest = False
    if not infos:
        raise DatasetError("no trial files found (expected *.txt logs or a manifest.csv)", path=folder)
    tc = None
    if cache:
        from limbwatch.cache import TrialCache

        tc = TrialCache(None if cache is True else Path(cache))
    return Dataset(root=folder.resolve(), infos=infos, has_manifest=has_manifest, cache=tc)


def write_manifest(path: str | Path, rows: Iterable[Mapping[str, object]]) -> None:
    """Write a manifest (atomically) with the spec's columns; ``None`` becomes an empty field."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(MANIFEST_COLUMNS)
    for r in rows:
        unknown = set(r) - set(MANIFEST_COLUMNS)
        if unknown:
            raise ValueError(f"unknown manifest columns {sorted(unknown)}")
        w.writerow(["" if r.get(c) is None else str(r.get(c)) for c in MANIFEST_COLUMNS])
    atomic_write_text(path, buf.getvalue())
