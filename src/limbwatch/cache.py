"""A Parquet cache of parsed trials, keyed by the content hash of each file.

An entry is ``<root>/<sha256 of the file's bytes + parser version>.parquet``: the
records (limb, time, line, and ``values``: each record's channels as one fixed-size binary
value, float64 little-endian, so a hit decodes one column and views it in place) and, in the
schema metadata, the channel list and the parse report as JSON. Parquet holds data only, so a cache file from a
stranger cannot run code. A changed file has another hash, so it misses the cache.

A dataset read as a whole (:meth:`TrialCache.read_many`, used by
``Dataset.load_all``) is also kept as one *pack*, ``packs/<hash of the files'
content hashes>.parquet``, so that reading it again is one Parquet read. A
changed file changes its hash and so the pack's: only that file is parsed again,
and a new pack is written.

Bags (issue 29) are kept the same way, :meth:`TrialCache.read_bag`: the key hashes every file of the
bag (a rosbag2 folder's metadata.yaml and data files, or the one ``.mcap``/``.db3``/``.bag``), read
1 MiB at a time, with the robot profile (its content) and the topic, since the records depend on them.

Hashing is the largest cost of a hit, so, as git's index does, ``index.json``
remembers each file's hash with its size, mtime (ns) and inode: while those are
unchanged the hash is taken as known. ``TrialCache(verify=True)`` always hashes.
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
from limbwatch.trial import Channel, LimbRecords, MotionSpec, ParseReport, Trial

#: Bump when parsing changes what it keeps: old entries then miss.
PARSER_VERSION = "3"  # 2: time_outlier (longest in-order run per limb), UTF-8 BOM stripped, |x| > float32 max non_finite;
#                       3: one metadata document per entry (limbwatch.trial), the channels row-major in one
#                          fixed-size binary column ``values``


#: Bump when the bag reader changes what it keeps.
BAG_READER_VERSION = "1"
_INDEX_VERSION_KEY = "_limbwatch_versions"
_INDEX_VERSION = f"parser {PARSER_VERSION}, bags {BAG_READER_VERSION}"


def default_cache_dir() -> Path:
    env = os.environ.get("LIMBWATCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(base) / "limbwatch"


def content_key(data: bytes) -> str:
    h = hashlib.sha256(data)
    h.update(b"limbwatch-parser-" + PARSER_VERSION.encode())
    return h.hexdigest()[:40]


def _bag_stat(path: str) -> tuple[list[str], list[int]]:
    """The files whose bytes make a bag (a folder's regular files, sorted, or the file itself), as strings, and
    their stamps (size, mtime ns, inode each), in one directory pass."""
    try:
        it = os.scandir(path)
    except NotADirectoryError:
        st = os.stat(path)
        return [path], [st.st_size, st.st_mtime_ns, st.st_ino]
    with it:
        entries = sorted((e for e in it if not e.name.startswith(".") and e.is_file()), key=lambda e: e.name)
    stamp = []
    for e in entries:
        st = e.stat()
        stamp.extend([st.st_size, st.st_mtime_ns, st.st_ino])
    return [e.path for e in entries], stamp


def files_key(files: list[Path]) -> str:
    """The content hash of several files (names, sizes and bytes), read 1 MiB at a time."""
    h = hashlib.sha256(b"limbwatch-bag-" + BAG_READER_VERSION.encode() + b"-" + PARSER_VERSION.encode())
    for f in files:
        h.update(f.name.encode() + b"\0" + str(f.stat().st_size).encode() + b"\0")
        with open(f, "rb") as fh:
            while True:
                b = fh.read(1 << 20)
                if not b:
                    break
                h.update(b)
    return h.hexdigest()[:40]


def profile_fingerprint(profile) -> str:
    """What of a profile the records depend on (its content, not where it was read from); None: detected."""
    if profile is None:
        return "detect"
    import dataclasses

    from limbwatch.profiles import load_profile

    prof = load_profile(profile)
    return hashlib.sha256(repr(dataclasses.replace(prof, path=None)).encode()).hexdigest()[:16]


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
    C = len(trial.channels)
    if C:  # every record's channels as one row-major fixed-size value: a hit is one decode and a zero-copy view
        v = np.ascontiguousarray(v, dtype="<f8")
        cols["values"] = pa.FixedSizeBinaryArray.from_buffers(pa.binary(8 * C), len(v), [None, pa.py_buffer(v)])
    doc = {"channels": [[c.name, c.unit, c.description] for c in trial.channels], "report": trial.report.to_dict(),
           "motion": [trial.motion.channel, trial.motion.rms_threshold]}
    if trial.limb_names:
        doc["limb_names"] = {str(lb.code): n for lb, n in trial.limb_names.items()}
    # one metadata document (one JSON decode on a hit), and the channel list apart for a pack's shared header
    meta = {b"limbwatch.trial": json.dumps(doc).encode(), b"limbwatch.channels": json.dumps(doc["channels"]).encode(),
            b"limbwatch.parser": PARSER_VERSION.encode()}
    # Non-nullable columns: Parquet then stores no definition levels, and decodes about twice as fast.
    schema = pa.schema([pa.field(k, v.type, nullable=False) for k, v in cols.items()], metadata=meta)
    return pa.table(cols, schema=schema)


def _write_parquet(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="none", use_dictionary=False, write_statistics=False,
                   data_page_size=8 << 20)
    return buf.getvalue()


_CODE_BOUNDS = np.array([lb.code for lb in ARRAY_ORDER] + [len(ARRAY_ORDER)], dtype=np.int8)


def _numpy(col: pa.ChunkedArray) -> np.ndarray:
    """A column as NumPy (zero copy for one chunk of a non-null numeric column: ChunkedArray.to_numpy costs ~4x)."""
    return col.chunk(0).to_numpy() if col.num_chunks == 1 else col.to_numpy()


def _values(table: pa.Table, n_channels: int) -> np.ndarray:
    """(rows, channels) float64: the ``values`` column (each row's channels, little-endian, row-major) viewed in
    place where it is one chunk (a pack's slice included), copied once otherwise."""
    n = table.num_rows
    if not n_channels:
        return np.zeros((n, 0))
    col = table.column(3)
    if not pa.types.is_fixed_size_binary(col.type) or col.type.byte_width != 8 * n_channels:
        raise ValueError(f"values column of type {col.type}, not fixed_size_binary[{8 * n_channels}]")
    a = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    return np.frombuffer(a.buffers()[1], dtype="<f8", count=n * n_channels,
                         offset=a.offset * 8 * n_channels).reshape(n, n_channels)


def table_to_trial(table: pa.Table, source: str | None) -> Trial:
    meta = table.schema.metadata or {}
    if b"limbwatch.trial" in meta:
        doc = json.loads(meta[b"limbwatch.trial"])
    else:  # a pack's part: the shared channel list and the trial's own report
        doc = {"channels": json.loads(meta[b"limbwatch.channels"]), "report": json.loads(meta[b"limbwatch.report"])}
    channels = tuple(Channel(*c) for c in doc["channels"])
    report = ParseReport.from_dict(doc["report"])
    report.source = source
    limb, t, line = (_numpy(table.column(i)) for i in range(3))
    values = _values(table, len(channels))
    # Rows are grouped by limb in code order (trial_to_table writes them so): slice, don't mask.
    if limb.size and np.any(np.diff(limb) < 0):
        order = np.argsort(limb, kind="stable")
        limb, t, line, values = limb[order], t[order], line[order], values[order]
    bounds = np.searchsorted(limb, _CODE_BOUNDS).tolist()
    records = {}
    for i, lb in enumerate(ARRAY_ORDER):
        a, b = bounds[i], bounds[i + 1]
        if b > a:
            records[lb] = LimbRecords(t[a:b], values[a:b], line[a:b])
    extra = {}
    if "motion" in doc:
        ch, thr = doc["motion"]
        extra["motion"] = MotionSpec(ch, float(thr))
    if "limb_names" in doc:
        extra["limb_names"] = {Limb(int(k)): v for k, v in doc["limb_names"].items()}
    return Trial(records=records, channels=channels, source=source, report=report, **extra)


class TrialCache:
    """Read trials through the cache: parse on a miss and store the result; read Parquet on a hit."""

    def __init__(self, root: str | Path | None = None, *, verify: bool = False):
        self.root = Path(root) if root is not None else default_cache_dir()
        self.verify = verify
        self.hits = 0
        self.misses = 0
        self._index: dict[str, list] | None = None

    def entry(self, key: str) -> Path:
        return self.root / f"{key}.parquet"

    def key_of(self, path: Path) -> str:
        """The content key of a file (from the stat index while the file is unchanged)."""
        path = Path(path)
        try:
            st = path.stat()
            stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
            index = self._load_index()
            known = index.get(str(path.resolve()))
            if not self.verify and known and known[:3] == stamp:
                return str(known[3])
            key = content_key(path.read_bytes())
        except OSError as exc:
            raise ParseError(f"cannot read: {exc.strerror or exc}", path=path, reason="io") from None
        index[str(path.resolve())] = [*stamp, key]
        return key

    def read_many(self, paths: list[Path]) -> list[Trial]:
        """Read several files; a set read before comes back from one pack file."""
        paths = [Path(p) for p in paths]
        keys = [self.key_of(p) for p in paths]
        pack_key = hashlib.sha256("\n".join(keys).encode()).hexdigest()[:40]
        pack = self.root / "packs" / f"{pack_key}.parquet"
        trials = self._read_pack(pack, paths)
        if trials is not None:
            self.hits += len(paths)
            return trials
        trials = [self.read(p) for p in paths]
        tables = []
        for i, t in enumerate(trials):
            tb = trial_to_table(t)
            tables.append(tb.append_column(pa.field("trial", pa.int32(), nullable=False),
                                           pa.array(np.full(tb.num_rows, i, dtype=np.int32))))
        meta = {
            b"limbwatch.pack": json.dumps([json.dumps(t.report.to_dict()) for t in trials]).encode(),
            b"limbwatch.channels": tables[0].schema.metadata[b"limbwatch.channels"] if tables else b"[]",
            b"limbwatch.parser": PARSER_VERSION.encode(),
        }
        combined = pa.concat_tables([t.replace_schema_metadata(None) for t in tables]).replace_schema_metadata(meta)
        try:
            atomic_write_bytes(pack, _write_parquet(combined))
        except OSError:
            pass
        self._save_index()
        return trials

    @staticmethod
    def _read_pack(pack: Path, paths: list[Path]) -> list[Trial] | None:
        if not pack.is_file():
            return None
        try:
            table = pq.ParquetFile(pack, memory_map=True).read(use_threads=False)
            meta = table.schema.metadata
            reports = json.loads(meta[b"limbwatch.pack"])
            if len(reports) != len(paths):
                return None
            trial_col = table.column("trial").to_numpy()
            bounds = np.searchsorted(trial_col, np.arange(len(paths) + 1))
            out = []
            for i, p in enumerate(paths):
                part = table.slice(int(bounds[i]), int(bounds[i + 1] - bounds[i]))
                part = part.replace_schema_metadata({b"limbwatch.channels": meta[b"limbwatch.channels"],
                                                     b"limbwatch.report": reports[i].encode()})
                out.append(table_to_trial(part, str(p)))
            return out
        except Exception:
            return None

    def _load_index(self) -> dict[str, list]:
        """``index.json``: per file (or bag) its stamp and content key. The keys are salted with the parser's and
        the bag reader's versions, so an index written by another version is dropped, not trusted (else its
        stamps would lead a new version to the old entries)."""
        if self._index is None:
            try:
                self._index = json.loads((self.root / "index.json").read_text())
                if not isinstance(self._index, dict) or self._index.get(_INDEX_VERSION_KEY) != _INDEX_VERSION:
                    self._index = {}
            except (OSError, ValueError):
                self._index = {}
            self._index[_INDEX_VERSION_KEY] = _INDEX_VERSION
        return self._index

    def _save_index(self) -> None:
        try:
            atomic_write_bytes(self.root / "index.json", json.dumps(self._load_index()).encode())
        except OSError:
            pass

    def read_bag(self, path: str | Path, *, profile=None, topic: str | None = None) -> Trial:
        """A bag's trial (:func:`limbwatch.bags.read_bag`) through the cache: read on a miss, Parquet on a hit."""
        from limbwatch.bags import read_bag

        spath = os.fspath(path)
        path = Path(path)
        try:
            files, stamp = _bag_stat(spath)
        except OSError:
            return read_bag(path, profile=profile, topic=topic)  # a missing bag: the reader's error
        index = self._load_index()
        ikey = "bag:" + os.path.abspath(spath)  # the stat stamp (size, mtime, inode) guards the name
        known = index.get(ikey)
        try:
            if not self.verify and known and known[:-1] == stamp:
                content = str(known[-1])
            else:
                content = files_key([Path(f) for f in files])
        except OSError as exc:
            raise ParseError(f"cannot read: {exc.strerror or exc}", path=path, reason="io") from None
        index[ikey] = [*stamp, content]
        key = hashlib.sha256(f"{content}|{profile_fingerprint(profile)}|{topic or ''}".encode()).hexdigest()[:40]
        entry = os.path.join(self.root, "bags", key + ".parquet")
        trial = self._read_entry(entry, spath)
        if trial is not None:
            self.hits += 1
            if known is None or known[:-1] != stamp:
                self._save_index()
            return trial
        self.misses += 1
        trial = read_bag(path, profile=profile, topic=topic)
        try:
            atomic_write_bytes(Path(entry), _write_parquet(trial_to_table(trial)))
        except OSError:
            pass
        self._save_index()
        return trial

    def read(self, path: str | Path) -> Trial:
        path = Path(path)
        try:
            st = path.stat()
        except OSError as exc:
            raise ParseError(f"cannot read: {exc.strerror or exc}", path=path, reason="io") from None
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        index = self._load_index()
        known = index.get(str(path.resolve()))
        if not self.verify and known and known[:3] == stamp:
            entry = self.entry(str(known[3]))
            trial = self._read_entry(entry, path)
            if trial is not None:
                self.hits += 1
                return trial
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ParseError(f"cannot read: {exc.strerror or exc}", path=path, reason="io") from None
        key = content_key(data)
        entry = self.entry(key)
        index[str(path.resolve())] = [*stamp, key]
        trial = self._read_entry(entry, path)
        if trial is not None:
            self.hits += 1
            self._save_index()
            return trial
        self.misses += 1
        trial = parse_log_bytes(data, source=str(path))
        try:
            atomic_write_bytes(entry, _write_parquet(trial_to_table(trial)))
        except OSError:
            pass  # a read-only cache folder still reads: the cache is an optimisation
        self._save_index()
        return trial

    @staticmethod
    def _read_entry(entry: str | Path, path: str | Path) -> Trial | None:
        """The cached trial, or None when there is no entry or it is damaged (then it is a miss)."""
        try:
            f = pa.OSFile(os.fspath(entry))  # read by Parquet's own reader: no copy of the whole file first
        except OSError:
            return None
        try:
            with f:
                table = pq.ParquetFile(f, pre_buffer=False).read(use_threads=False)
            return table_to_trial(table, os.fspath(path))
        except Exception:
            return None
