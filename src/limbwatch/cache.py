"""A Parquet cache of parsed trials, keyed by the content hash of each file.

An entry is ``<root>/<blake2b of the file's bytes + parser version>.parquet``: the
records (limb, time, channels, line) and, in the schema metadata, the channel list
and the parse report as JSON. Parquet holds data only, so a cache file from a
stranger cannot run code. A changed file has another hash, so it misses the cache.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from limbwatch.errors import ParseError
from limbwatch.fsutil import atomic_write_bytes
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.logs import parse_log_bytes
from limbwatch.trial import Channel, LimbRecords, ParseReport, Trial

#: Bump when parsing changes what it keeps: old entries then miss.
PARSER_VERSION = "1"


def default_cache_dir() -> Path:
    env = os.environ.get("LIMBWATCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(base) / "limbwatch"


def content_key(data: bytes) -> str:
    h = hashlib.blake2b(data, digest_size=20)
    h.update(b"limbwatch-parser-" + PARSER_VERSION.encode())
    return h.hexdigest()


def trial_to_table(trial: Trial) -> pa.Table:
    limbs, times, vals, lines = [], [], [], []
    for limb in trial.limbs:
        rec = trial.records[limb]
        limbs.append(np.full(len(rec), limb.code, dtype=np.int8))
        times.append(rec.time_ms)
        vals.append(rec.values)
        lines.append(rec.lines if rec.lines is not None else np.zeros(len(rec), dtype=np.int64))
    v = np.concatenate(vals) if vals else np.zeros((0, len(trial.channels)))
    cols = {
        "limb": pa.array(np.concatenate(limbs) if limbs else np.zeros(0, np.int8)),
        "time_ms": pa.array(np.concatenate(times) if times else np.zeros(0)),
        "line": pa.array(np.concatenate(lines).astype(np.int64) if lines else np.zeros(0, np.int64)),
    }
    for i, ch in enumerate(trial.channels):
        cols[ch.name] = pa.array(v[:, i])
    meta = {
        b"limbwatch.channels": json.dumps([[c.name, c.unit, c.description] for c in trial.channels]).encode(),
        b"limbwatch.report": json.dumps(trial.report.to_dict()).encode(),
        b"limbwatch.parser": PARSER_VERSION.encode(),
    }
    return pa.table(cols).replace_schema_metadata(meta)


def table_to_trial(table: pa.Table, source: str | None) -> Trial:
    meta = table.schema.metadata or {}
    channels = tuple(Channel(*c) for c in json.loads(meta[b"limbwatch.channels"]))
    report = ParseReport.from_dict(json.loads(meta[b"limbwatch.report"]))
    report.source = source
    limb = table.column("limb").to_numpy()
    t = table.column("time_ms").to_numpy()
    line = table.column("line").to_numpy()
    values = np.column_stack([table.column(c.name).to_numpy() for c in channels])
    records = {}
    for lb in ARRAY_ORDER:
        sel = limb == lb.code
        if sel.any():
            records[Limb(lb.code)] = LimbRecords(t[sel], values[sel], line[sel])
    return Trial(records=records, channels=channels, source=source, report=report)


class TrialCache:
    """Read trials through the cache: parse on a miss and store the result; read Parquet on a hit."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else default_cache_dir()
        self.hits = 0
        self.misses = 0

    def entry(self, key: str) -> Path:
        return self.root / f"{key}.parquet"

    def read(self, path: str | Path) -> Trial:
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ParseError(f"cannot read: {exc.strerror or exc}", path=path, reason="io") from None
        key = content_key(data)
        entry = self.entry(key)
        if entry.is_file():
            try:
                trial = table_to_trial(pq.read_table(entry), str(path))
                self.hits += 1
                return trial
            except Exception:  # a damaged entry is a miss, and gets rewritten
                pass
        self.misses += 1
        trial = parse_log_bytes(data, source=str(path))
        buf = io.BytesIO()
        pq.write_table(trial_to_table(trial), buf, compression="zstd")
        try:
            atomic_write_bytes(entry, buf.getvalue())
        except OSError:
            pass  # a read-only cache folder still reads: the cache is an optimisation
        return trial
