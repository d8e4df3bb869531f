"""``limbwatch inspect``: a summary per trial file."""

from __future__ import annotations

from pathlib import Path

from limbwatch.cache import TrialCache
from limbwatch.dataset import MANIFEST, TrialInfo, condition_of_folder, load_dataset, read_manifest
from limbwatch.errors import LimbwatchError
from limbwatch.logs import read_log
from limbwatch.motion import in_motion
from limbwatch.readers import check_options, is_joint_log, read_any, sniff
from limbwatch.trial import Trial


def summarize(trial: Trial, info: TrialInfo | None = None) -> dict:
    """The ``inspect`` row of one trial (the keys of ``inspect --json``)."""
    grid = trial.grid()
    moving = in_motion(grid)
    rate = grid.rate_hz
    # With records off the grid (a garbled time stamp, a second capture after a long silence),
    # the duration is the grid's: the span of the records used.
    duration = trial.duration_s if not grid.off_grid else (float(grid.time_s[-1]) if grid.n_ticks else 0.0)
    return {
        "file": trial.source,
        "condition": None if info is None or info.condition is None else info.condition.value,
        "fault_time_ms": None if info is None else info.fault_time_ms,
        "duration_s": round(duration, 3),
        "rate_hz": round(rate, 3),
        "records": trial.report.records_kept,
        "gaps": grid.missing,
        "gap_runs": len(grid.gap_runs()),
        "skipped": trial.report.skipped,
        "skipped_by_reason": {k: v for k, v in trial.report.skipped_by_reason.items() if v},
        "off_grid": grid.off_grid,
        "in_motion_s": round(float(moving.sum()) / rate, 3) if rate > 0 else 0.0,
    }


def _infos_for_file(path: Path) -> TrialInfo:
    """A lone file's label: its folder's manifest row if there is one, else its parent folder's name."""
    manifest = path.parent / MANIFEST
    if manifest.is_file():
        try:
            for info in read_manifest(manifest):
                if info.path == path.resolve():
                    return info
        except LimbwatchError:
            pass
    return TrialInfo(path=path.resolve(), condition=condition_of_folder(path.parent.name))


def inspect_paths(paths: list[Path], *, cache: bool = True) -> list[dict]:
    """One row per trial file under ``paths``; a file that cannot be read gets an ``error`` row."""
    tc = TrialCache() if cache else None
    rows: list[dict] = []
    for p in paths:
        if p.is_dir() and not is_joint_log(p):
            try:
                infos = list(load_dataset(p, cache=False).infos)
            except LimbwatchError as exc:  # a malformed manifest, an empty folder
                rows.append({"file": str(p), "error": str(exc)})
                continue
        else:
            infos = [_infos_for_file(p)]
        for info in infos:
            try:
                kind = sniff(info.path)
                check_options(info.path, kind)
                if kind != "text":  # bags through the Parquet cache; joint CSVs are read
                    trial = read_any(info.path, cache=tc)
                else:
                    trial = tc.read(info.path) if tc is not None else read_log(info.path)
                rows.append(summarize(trial, info))
            except LimbwatchError as exc:
                rows.append({"file": str(info.path), "error": str(exc)})
    return rows


def render_table(rows: list[dict]) -> str:
    head = f"{'file':<40} {'cond':>4} {'dur s':>7} {'rate':>6} {'records':>8} {'gaps':>5} " \
           f"{'skip':>5} {'motion s':>8}  skipped by reason"
    out = [head, "-" * len(head)]
    for r in rows:
        name = Path(r["file"]).name if r.get("file") else "?"
        if "error" in r:
            out.append(f"{name:<40} error: {r['error']}")
            continue
        reasons = ", ".join(f"{k}={v}" for k, v in r["skipped_by_reason"].items()) or "-"
        if r.get("off_grid"):
            reasons += f"; off the grid: {r['off_grid']}"
        out.append(
            f"{name:<40} {r['condition'] or '-':>4} {r['duration_s']:>7.1f} {r['rate_hz']:>6.1f} "
            f"{r['records']:>8} {r['gaps']:>5} {r['skipped']:>5} {r['in_motion_s']:>8.1f}  {reasons}"
        )
    return "\n".join(out)
