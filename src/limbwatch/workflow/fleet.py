"""A fleet of logs judged at once (issue 29): ``limbwatch diagnose MODEL FOLDER/ --executor ray``.

The work of one log is four stages, :func:`read_stage` (the bag or log, through the Parquet cache),
:func:`grid_stage` (the grid and motion mask), :func:`score_stage` (the model's scores and gate) and
:func:`verdict_stage` (the Diagnoser's verdict, as ``diagnose --json`` gives it). Two executors run them:

* ``local`` (the default): one log after the other, in this process;
* ``ray``: a Ray Data pipeline, ``from_items(paths).map(read → grid → score → verdict)``, on the Ray
  cluster ``RAY_ADDRESS`` names (``ray start --head`` on the head node, see docs/fleet.md), else on a local
  Ray cluster started here (``--ray-cpus N`` CPUs). Results come back as they finish.

Either way each log gives one result line (a JSON object, the ``diagnose --json`` row; ``{"file", "error"}``
for a log that cannot be read, its error on one line), appended to ``--jsonl OUT`` as it comes (each on disk
before the next): a rerun skips the logs OUT already holds a verdict for (resumable), and retries the errors.
The Diagnoser is loaded once per worker process.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from limbwatch.errors import InputError, LimbwatchError

EXECUTORS = ("local", "ray")
_DIAGNOSERS: dict[tuple[str, bool], object] = {}


def expand_inputs(paths: Iterable[str | Path]) -> list[Path]:
    """The logs of ``paths``: a folder that is not itself a bag stands for the logs below it (as a dataset's)."""
    from limbwatch.bags import is_bag
    from limbwatch.dataset import discover_logs

    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and not is_bag(p):
            found = discover_logs(p)
            if not found:
                raise InputError("no gait logs in the folder", path=p)
            out.extend(found)
        else:
            out.append(p)
    return out


def judged_in(out: Path | None) -> set[str]:
    """The files ``out`` (a JSON-lines result file) holds a result for (not an error); a cut last line is ignored."""
    if out is None or not Path(out).is_file():
        return set()
    done = set()
    with open(out, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if isinstance(row, dict) and "file" in row and "error" not in row:
                done.add(str(row["file"]))
    return done


def _diagnoser(model: str, uncalibrated: bool):
    key = (str(model), bool(uncalibrated))
    d = _DIAGNOSERS.get(key)
    if d is None:
        from limbwatch.workflow.model import Model

        d = _DIAGNOSERS[key] = Model.load(Path(model), uncalibrated=uncalibrated).diagnoser
    return d


def _guard(stage: Callable[[dict], dict]) -> Callable[[dict], dict]:
    """A row that failed an earlier stage passes on; a stage's error becomes the row's one-line error."""

    def run(row: dict, **kw) -> dict:
        if row.get("error") is not None:
            return row
        try:
            return stage(row, **kw)
        except LimbwatchError as exc:
            return {"file": row["file"], "error": str(exc)}
        except Exception as exc:  # a damaged log must not stop the fleet: named, on one line
            msg = " ".join(str(exc).split()) or type(exc).__name__
            return {"file": row["file"], "error": f"{row['file']}: {type(exc).__name__}: {msg}"}

    run.__name__ = stage.__name__
    return run


@_guard
def read_stage(row: dict, *, cache: bool = True, profile=None, topic=None) -> dict:
    from limbwatch.cache import TrialCache
    from limbwatch.readers import read_any, set_defaults

    set_defaults(profile=profile, topic=topic)
    trial = read_any(Path(row["file"]), cache=TrialCache() if cache else None)
    return {"file": row["file"], "trial": trial}


@_guard
def grid_stage(row: dict) -> dict:
    from limbwatch.detect.features import trial_features

    return {"file": row["file"], "features": trial_features(row["trial"], name=row["file"])}


@_guard
def score_stage(row: dict, *, model: str, uncalibrated: bool = False) -> dict:
    scores, gate = _diagnoser(model, uncalibrated).trial_scores(row["features"])
    return {"file": row["file"], "features": row["features"], "scores": scores, "gate": gate}


@_guard
def verdict_stage(row: dict, *, model: str, uncalibrated: bool = False) -> dict:
    from limbwatch.workflow.cli.diagnose import assessment_row

    d = _diagnoser(model, uncalibrated)
    a = d.diagnose_scores(row["features"], row["scores"], row["gate"])
    return {"file": row["file"], "result": json.dumps(assessment_row(d, row["file"], a))}


@_guard
def summary_stage(row: dict) -> dict:
    """``inspect``'s row of the trial (its grid, gaps, skips, time in motion)."""
    from limbwatch.inspect import _infos_for_file, summarize

    return {"file": row["file"], "result": json.dumps(summarize(row["trial"], _infos_for_file(Path(row["file"]))))}


def stages(task: str, model: str | None, *, uncalibrated: bool = False, cache: bool = True, profile=None,
           topic=None) -> list[tuple[Callable, dict]]:
    """The pipeline of ``task``: diagnose (read, grid, score, verdict) or inspect (read, summary)."""
    read = (read_stage, {"cache": cache, "profile": profile, "topic": topic})
    if task == "inspect":
        return [read, (summary_stage, {})]
    m = {"model": str(Path(model).resolve()), "uncalibrated": uncalibrated}
    return [read, (grid_stage, {}), (score_stage, m), (verdict_stage, m)]


def _result(row: dict) -> dict:
    if row.get("error") is not None:
        return {"file": row["file"], "error": row["error"]}
    return json.loads(row["result"])


def run_local(files: list[str], pipeline: list[tuple[Callable, dict]]) -> Iterator[dict]:
    for f in files:
        yield _result(chain({"file": f}, pipeline=pipeline))


def init_ray(num_cpus: int | None = None) -> None:
    """Connect to the cluster ``RAY_ADDRESS`` names, else start a local one (``num_cpus``: its size)."""
    import logging

    import ray

    if ray.is_initialized():
        return
    address = os.environ.get("RAY_ADDRESS") or None
    os.environ.setdefault("RAY_DATA_LOG_LEVEL", "ERROR")  # one line per log on stdout, ours the only bar
    kw = {}
    if not address:  # a local cluster: its workers inherit this environment, limbwatch importable as here
        src = str(Path(__file__).resolve().parents[2])
        paths = [src, *(str(Path(p).resolve()) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)]
        os.environ["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
        kw = {"num_cpus": num_cpus, "include_dashboard": False}
    ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False, **kw)


def run_ray(files: list[str], pipeline: list[tuple[Callable, dict]], *, num_cpus: int | None = None
            ) -> Iterator[dict]:
    """The pipeline on Ray Data: ``from_items(files).map(stages)``; rows as they finish.

    The stages of a file run one after the other in one ``map`` call: a trial, its grid and its scores stay in
    the worker's memory. (With a ``map`` per stage Ray serialised each stage's rows, trials and grids, into
    Arrow blocks between them: on one CPU it judged 0.7 small bags/s where the local run judged 3.5.)"""
    import ray

    init_ray(num_cpus)
    ctx = ray.data.DataContext.get_current()
    ctx.enable_progress_bars = False  # ours is the one bar, in logs
    ds = ray.data.from_items([{"file": f} for f in files], override_num_blocks=max(1, min(len(files), 1000)))
    for row in ds.map(chain, fn_kwargs={"pipeline": pipeline}).iter_rows():
        yield _result(row)


def chain(row: dict, *, pipeline: list[tuple[Callable, dict]]) -> dict:
    """One file through every stage of ``pipeline``; the row Ray carries back is the result's only."""
    for fn, kw in pipeline:
        row = fn(row, **kw)
    return {"file": row["file"], "error": row.get("error"), "result": row.get("result")}


def run_fleet(files: list[Path], model: str | Path | None, *, task: str = "diagnose", executor: str = "local", jsonl: str | Path | None = None,
              uncalibrated: bool = False, cache: bool = True, num_cpus: int | None = None,
              progress: bool | None = None, profile=None, topic=None, desc: str = "diagnose"
              ) -> tuple[list[dict], int]:
    """Judge (``task`` diagnose) or summarise (inspect) ``files`` (``executor`` local or ray); ``jsonl``: append
    each result there, skipping the files it holds a result for (a verdict, or an inspect summary).

    Returns the new results (in the order they finished) and how many files were skipped as already judged."""
    if executor not in EXECUTORS:
        raise InputError(f"--executor {executor!r}: choose from {', '.join(EXECUTORS)}")
    from limbwatch.fsutil import LineAppender

    done = judged_in(Path(jsonl)) if jsonl is not None else set()
    names = [str(f) for f in files]
    todo = [f for f in names if f not in done]
    skipped = len(names) - len(todo)
    out = LineAppender(str(jsonl), what="result") if jsonl is not None else None
    if progress is None:
        progress = sys.stderr.isatty()
    try:
        from tqdm import tqdm
    except ImportError:  # the bar is tqdm's (the ray extra brings it); without it, no bar
        progress = False

        def tqdm(**kw):
            class _NoBar:
                def update(self, n):
                    pass

                def close(self):
                    pass

            return _NoBar()

    bar = tqdm(total=len(todo), unit="log", file=sys.stderr, disable=not progress, desc=desc)
    results: list[dict] = []
    try:
        if todo:
            pipe = stages(task, None if model is None else str(model), uncalibrated=uncalibrated, cache=cache,
                          profile=profile, topic=topic)
            it = run_ray(todo, pipe, num_cpus=num_cpus) if executor == "ray" else run_local(todo, pipe)
            for r in it:
                results.append(r)
                if out is not None:
                    out.append(json.dumps(r, allow_nan=False))
                bar.update(1)
    finally:
        bar.close()
        if out is not None:
            out.close()
    return results, skipped
