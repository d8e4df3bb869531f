"""A columnar JointState reader: bags read straight into NumPy arrays, block by block (issue 29).

:func:`limbwatch.bags.read_bag` goes through here first; rosbags (``AnyReader`` and its
``deserialize``) stays the reference, and the fallback for what this reader does not know.

* **Containers.** MCAP (a rosbag2 folder's ``.mcap`` files or a lone ``.mcap``): the file is
  read record by record, each chunk decompressed (lz4, zstd or none) and checked against its
  CRC, its messages sorted by log time as rosbags sorts them; a block is one chunk. sqlite3
  (``.db3``): the query rosbags runs, fetched 16,384 rows at a time. ROS 1 ``.bag`` (v2.0): the connections from the index
  section's records, then each chunk (none, lz4 or bz2) read in order as a block, runs of message
  records of one layout located at once (a bag without its index is refused, as rosbags refuses it).
* **Decoding.** ``sensor_msgs/msg/JointState`` has one fixed layout: the header (stamp, frame
  id), then the names and three float64 sequences. The first message of a block gives a
  template: its byte layout. Every message of the block with the same length and the same
  bytes outside the stamp and the floats (frame id, names, counts) shares it, and is decoded by
  gathering its bytes into arrays (no per-message Python). A message that does not share it is
  parsed alone (CDR or ROS 1 rules, as rosbags serialises them) and, when that fails, handed to
  rosbags' ``deserialize``: what rosbags cannot read is ``malformed_message``, as before.
* **Mapping.** The profile's columns are gathered per group of messages with the same joint
  names; ``missing_joint``, ``missing_field``, ``non_finite`` and ``time_backwards`` are decided
  on the arrays with the rules of :class:`limbwatch.bags.JointMapper` (a record whose time is
  before the limb's last kept one is ``time_backwards``: the running maximum of the candidates).
* **Truncation and damage.** The bag ends inside a record, a chunk fails its CRC or does not
  decompress: ``truncated`` is counted at the next message and what came before is kept (as
  rosbags' iteration failing is counted by the reference reader). A cut MCAP (no footer) still
  gives its complete chunks, where rosbags refuses the file.

What this reader does not take (a schema other than JointState's standard fields, a message
encoding other than ``cdr``, big-endian CDR, chunks whose times overlap, a compressed rosbag2
folder) raises :class:`Fallback`, and :func:`limbwatch.bags.read_bag` reads through rosbags.

:func:`iter_blocks` is the streaming form: per block, the records of each limb and the skips;
memory is bounded by a block (``monitor --bag`` scores from the first block on).
"""

from __future__ import annotations

import os
import sqlite3
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError

JOINT_STATE = "sensor_msgs/msg/JointState"
_MAGIC = b"\x89MCAP0\r\n"
BLOCK_MESSAGES = 16384
#: The longest run of same-layout records checked at once (a longer run is taken in several steps).
RUN_MAX = 4096
#: ROS 1 JointState's md5sum (its definition's).
ROS1_MD5 = "3066dcd76a6cfaef579bd0f34173e9fd"
_JS_FIELDS = [("header", ("std_msgs/Header", "Header", "std_msgs/msg/Header")),
              ("name", ("string[]",)), ("position", ("float64[]",)), ("velocity", ("float64[]",)),
              ("effort", ("float64[]",))]


class Fallback(Exception):
    """The bag is in a layout this reader does not take: read it through rosbags."""


@dataclass
class _Conn:
    """What :func:`limbwatch.bags._joint_state_connections` reads of a connection."""

    id: int
    topic: str
    msgtype: str
    schema_ok: bool = True
    encoding: str = "cdr"


@dataclass
class RawBlock:
    """Raw messages of the JointState topic, in read order: ``buf[offs[i]:offs[i]+lens[i]]``."""

    buf: bytes
    offs: np.ndarray
    lens: np.ndarray
    receive_ns: np.ndarray


@dataclass
class Truncated:
    """The bag ends (or is damaged) here: nothing after is read."""

    detail: str


# ------------------------------------------------------------------------------------------- containers
def _schema_fields_ok(data: bytes) -> bool:
    """The top-level fields of a ros2msg (or ROS 1) definition are JointState's standard ones."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    fields = []
    for line in text.splitlines():
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        if s.startswith("==="):
            break
        parts = s.split()
        if len(parts) < 2 or "=" in s:  # a constant
            if "=" in s:
                continue
            return False
        fields.append((parts[0], parts[1]))
    if len(fields) != len(_JS_FIELDS):
        return False
    return all(n == want and t in types for (t, n), (want, types) in zip(fields, _JS_FIELDS, strict=True))


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0]


def _mstr(b, o):
    n = _u32(b, o)
    return b[o + 4:o + 4 + n].decode("utf-8", "replace"), o + 4 + n


class McapScan:
    """The records of one MCAP file, read in order: channels, schemas and blocks of JointState messages."""

    def __init__(self, path: Path):
        self.path = path
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[str, int, str]] = {}

    def summary_connections(self) -> list[_Conn] | None:
        """The channels of the summary section (None when the file has no readable footer)."""
        try:
            with open(self.path, "rb") as fh:
                fh.seek(0, 2)
                size = fh.tell()
                if size < 8 + 37:
                    return None
                fh.seek(size - 37)
                tail = fh.read(37)
                if tail[-8:] != _MAGIC or tail[0] != 0x02:
                    return None
                summary_start = struct.unpack_from("<Q", tail, 9)[0]
                if not summary_start:
                    return None
                fh.seek(summary_start)
                data = fh.read(size - 37 - summary_start)
        except OSError:
            return None
        pos = 0
        try:
            while pos + 9 <= len(data):
                op, ln = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
                body = data[pos + 9:pos + 9 + ln]
                self._meta(op, body)
                pos += 9 + ln
        except (struct.error, IndexError):
            return None
        return self.connections()

    def connections(self) -> list[_Conn]:
        out = []
        for cid, (topic, sid, enc) in sorted(self.channels.items()):
            name, senc, sdata = self.schemas.get(sid, ("", "", b""))
            ok = senc in ("ros2msg", "ros1msg") and _schema_fields_ok(sdata)
            out.append(_Conn(cid, topic, name, ok, enc))
        return out

    def _meta(self, op: int, body: bytes) -> None:
        if op == 0x03:  # Schema
            sid = struct.unpack_from("<H", body, 0)[0]
            name, o = _mstr(body, 2)
            enc, o = _mstr(body, o)
            n = _u32(body, o)
            self.schemas[sid] = (name, enc, body[o + 4:o + 4 + n])
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, o = _mstr(body, 4)
            enc, o = _mstr(body, o)
            self.channels[cid] = (topic, sid, enc)

    def blocks(self, want) -> Iterator[RawBlock | Truncated]:
        """Blocks of the messages whose channel ``want(channel id)`` takes; a :class:`Truncated` at a cut."""
        asked: dict[int, bool] = {}
        ask = want

        def want(cid):  # a channel is defined before its messages: ask once per channel
            got = asked.get(cid)
            if got is None:
                got = asked[cid] = bool(ask(cid))
            return got

        try:
            fh = open(self.path, "rb")  # noqa: SIM115
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror or exc}", path=self.path) from None
        with fh:
            if fh.read(8) != _MAGIC:
                raise InputError("not an MCAP file (no MCAP magic at its start)", path=self.path)
            loose: list[tuple[int, bytes]] = []  # messages outside chunks
            last_max = -1
            while True:
                head = fh.read(9)
                if not head:
                    yield Truncated("the file ends without a footer")
                    return
                if len(head) < 9:
                    yield Truncated("the file ends inside a record")
                    return
                op, ln = head[0], struct.unpack_from("<Q", head, 1)[0]
                if op == 0x02:  # Footer: the end
                    break
                if op == 0x0F:  # DataEnd: the summary follows
                    fh.seek(ln, 1)
                    continue
                body = fh.read(ln)
                if len(body) < ln:
                    yield Truncated("the file ends inside a record")
                    return
                if op in (0x03, 0x04):
                    self._meta(op, body)
                elif op == 0x05:
                    cid, _, log_ns = struct.unpack_from("<HIQ", body, 0)
                    if want(cid):
                        loose.append((log_ns, body[22:]))
                elif op == 0x06:
                    try:
                        blk = self._chunk(body, want)
                    except (ValueError, RuntimeError, struct.error, zlib.error) as exc:
                        yield Truncated(f"a damaged chunk ({exc})")
                        return
                    if blk is None:
                        continue
                    if blk.receive_ns.size:
                        if int(blk.receive_ns[0]) < last_max:
                            raise Fallback("chunks overlap in time")
                        last_max = int(blk.receive_ns[-1])
                        yield blk
            if loose:
                ts = np.array([t for t, _ in loose], np.int64)
                if last_max >= 0 or np.any(np.diff(ts) < 0):
                    raise Fallback("messages outside chunks")
                lens = np.array([len(d) for _, d in loose], np.int64)
                offs = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
                yield RawBlock(b"".join(d for _, d in loose), offs, lens, ts)

    def _chunk(self, body: bytes, want) -> RawBlock | None:
        _, _, usize, crc = struct.unpack_from("<QQQI", body, 0)
        comp, o = _mstr(body, 28)
        csize = struct.unpack_from("<Q", body, o)[0]
        data = body[o + 8:o + 8 + csize]
        if len(data) < csize:
            raise ValueError("chunk data cut short")
        if comp == "":
            raw = data
        elif comp == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(data)
        else:
            raise Fallback(f"chunk compression {comp!r}")
        if len(raw) != usize:
            raise ValueError(f"chunk size {len(raw)}, its header says {usize}")
        if crc and zlib.crc32(raw) != crc:
            raise ValueError("chunk CRC mismatch")
        offs, lens, times = [], [], []
        pos, n = 0, len(raw)
        unpack = struct.unpack_from
        arr = np.frombuffer(raw, np.uint8)
        so, sl, st = [], [], []  # single records (Python lists); runs go to offs, lens, times
        prev, alike = b"", 0
        while pos + 9 <= n:
            op, ln = unpack("<BQ", raw, pos)
            if op == 0x05 and ln >= 22:
                cid, _, log_ns = unpack("<HIQ", raw, pos + 9)
                stride = 9 + ln
                head = raw[pos:pos + 11]
                alike = alike + 1 if head == prev else 0
                prev = head
                m = min((n - pos) // stride, RUN_MAX)
                if alike >= 16 and m > 1:  # a run of records of one size and channel: the rest taken at once
                    starts = pos + np.arange(m, dtype=np.int64) * stride
                    hdr = arr[starts[:, None] + np.arange(11)[None, :]]
                    ok = (hdr == np.frombuffer(head, np.uint8)[None, :]).all(axis=1)
                    run = int(m if ok.all() else np.argmin(ok))
                    if run > 1:
                        if want(cid):
                            starts = starts[:run]
                            offs.append(starts + 9 + 22)
                            lens.append(np.full(run, ln - 22, np.int64))
                            times.append(arr[(starts + 9 + 6)[:, None] + np.arange(8)[None, :]].copy()
                                         .view("<u8")[:, 0].astype(np.int64))
                        pos += run * stride
                        continue
                if want(cid):
                    so.append(pos + 9 + 22)
                    sl.append(ln - 22)
                    st.append(log_ns)
            elif op == 0x05:
                raise ValueError("a message record shorter than its header")
            elif op in (0x03, 0x04):
                self._meta(op, raw[pos + 9:pos + 9 + ln])
            pos += 9 + ln
        if pos != n:
            raise ValueError("a record overruns its chunk")
        return _in_order(raw, offs, lens, times, so, sl, st)


def _rosbag2_files(folder: Path) -> tuple[str, list[Path], list[dict]]:
    """``(storage, data files, topics)`` of a rosbag2 folder's metadata.yaml."""
    import yaml

    try:
        meta = yaml.load((folder / "metadata.yaml").read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))[
            "rosbag2_bagfile_information"]
    except Exception:
        raise Fallback("metadata.yaml not read here") from None
    if not isinstance(meta, dict):  # a malformed metadata.yaml: rosbags' reader says what is wrong with it
        raise Fallback("metadata.yaml not a mapping")
    if meta.get("compression_mode") or meta.get("compression_format"):
        raise Fallback("a compressed rosbag2 bag")
    storage = meta.get("storage_identifier", "")
    try:
        files = [folder / f for f in meta.get("relative_file_paths", [])]
        topics = [t["topic_metadata"] for t in meta.get("topics_with_message_count", [])]
    except (TypeError, KeyError, AttributeError):
        raise Fallback("metadata.yaml of an unexpected shape") from None
    if storage not in ("mcap", "sqlite3") or not files:
        raise Fallback(f"storage {storage!r}")
    return storage, files, topics


# --------------------------------------------------------------------------------------------- sources
class BagBlocks:
    """A bag opened for block reading: ``connections`` (for the topic checks), then :meth:`blocks`."""

    def __init__(self, path: Path):
        self.path = path
        self.kind = None
        self.files: list[Path] = []
        if path.is_dir():
            storage, self.files, topics = _rosbag2_files(path)
            self.kind = storage
            for f in self.files:
                if not f.is_file():
                    raise InputError(f"cannot read the bag (truncated or damaged?): no file {f.name}", path=path)
            if storage == "mcap":
                # the channels of the files themselves (the topics and types metadata.yaml lists must agree)
                scans = [McapScan(f) for f in self.files]
                conns = scans[0].summary_connections()
                if conns is None:
                    self._meta_topics(topics)
                else:
                    self.connections = conns
                self._scans = scans
            else:
                self._open_sqlite()
        elif path.suffix.lower() == ".mcap":
            self.kind = "mcap"
            self.files = [path]
            self._scans = [McapScan(path)]
            if not path.is_file():
                raise InputError("no such bag", path=path)
            conns = self._scans[0].summary_connections()
            self.connections = conns if conns is not None else None
        elif path.suffix.lower() == ".db3":
            self.kind = "sqlite3"
            self.files = [path]
            self._open_sqlite()
        elif path.suffix.lower() == ".bag":
            self.kind = "ros1"
            self._open_ros1()
        else:
            raise Fallback("not a bag this reader knows")

    def _meta_topics(self, topics: list[dict]) -> None:
        self.connections = []
        for i, t in enumerate(topics):
            if t.get("serialization_format", "cdr") != "cdr":
                raise Fallback("a serialization other than cdr")
            self.connections.append(_Conn(-1 - i, t["name"], t["type"], True, "cdr"))

    # -- sqlite3
    def _open_sqlite(self) -> None:
        f = self.files[0]
        if len(self.files) != 1:
            raise Fallback("several .db3 files")
        try:
            self._db = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
            rows = self._db.execute("SELECT id, name, type, serialization_format FROM topics ORDER BY id").fetchall()
        except sqlite3.DatabaseError as exc:
            raise InputError(f"cannot read the bag (truncated or damaged?): {exc}", path=self.path) from None
        if any(r[3] != "cdr" for r in rows if r[2] == JOINT_STATE):
            raise Fallback("a serialization other than cdr")
        self.connections = [_Conn(int(r[0]), r[1], r[2]) for r in rows]

    def _sqlite_blocks(self, ids: list[int]) -> Iterator[RawBlock | Truncated]:
        q = ("SELECT topics.id,messages.timestamp,messages.data FROM messages JOIN topics ON "
             f"messages.topic_id=topics.id WHERE topics.id IN ({','.join('?' for _ in ids)}) ORDER BY timestamp")
        try:
            cur = self._db.execute(q, ids)
            while True:
                rows = cur.fetchmany(BLOCK_MESSAGES)
                if not rows:
                    return
                yield _raw_block([r[2] for r in rows], [r[1] for r in rows])
        except sqlite3.DatabaseError as exc:
            yield Truncated(str(exc))
        finally:
            self._db.close()

    # -- ROS 1
    def _open_ros1(self) -> None:
        """The connections of a ROS 1 bag, from the records of its index (as rosbags' reader opens it)."""
        try:
            conns = _ros1_connections(self.path)
        except FileNotFoundError:
            raise InputError("no such bag", path=self.path) from None
        except (OSError, ValueError, struct.error, KeyError) as exc:
            raise InputError(f"cannot read the bag (truncated or damaged?): {exc}", path=self.path) from None
        def norm(t):  # ROS 1's pkg/Type is rosbags' pkg/msg/Type
            pkg, _, name = t.partition("/")
            return f"{pkg}/msg/{name}" if name and "/" not in name else t

        self.connections = [_Conn(cid, topic, norm(mtype), md5 == ROS1_MD5 or norm(mtype) != JOINT_STATE, "ros1")
                            for cid, (topic, mtype, md5) in sorted(conns.items())]

    def _ros1_blocks(self, ids: list[int]) -> Iterator[RawBlock | Truncated]:
        yield from _ros1_scan(self.path, set(ids))

    def blocks(self, conns: list[_Conn]) -> Iterator[RawBlock | Truncated]:
        ids = [c.id for c in conns]
        if self.kind == "sqlite3":
            yield from self._sqlite_blocks(ids)
        elif self.kind == "ros1":
            yield from self._ros1_blocks(ids)
        else:
            topics = {c.topic for c in conns}
            for scan in self._scans:
                # channel ids are per file: take a file's channels by topic (and the JointState type)
                def want(cid, scan=scan):
                    ch = scan.channels.get(cid)
                    if ch is None or ch[0] not in topics:
                        return False
                    name, senc, sdata = scan.schemas.get(ch[1], ("", "", b""))
                    if name != JOINT_STATE:
                        return False
                    if ch[2] != "cdr" or senc != "ros2msg" or not _schema_fields_ok(sdata):
                        raise Fallback("a JointState schema or encoding this reader does not take")
                    return True

                for blk in scan.blocks(want):
                    yield blk
                    if isinstance(blk, Truncated):
                        return


def _in_order(raw: bytes, offs: list, lens: list, times: list, so: list, sl: list, st: list) -> RawBlock | None:
    """A chunk's messages (runs and single records) in file order, then sorted by time (stable), as rosbags."""
    if so:
        offs.append(np.array(so, np.int64))
        lens.append(np.array(sl, np.int64))
        times.append(np.array(st, np.int64))
    if not offs:
        return None
    o_, ln_, t = np.concatenate(offs), np.concatenate(lens), np.concatenate(times)
    if len(offs) > 1:
        k = np.argsort(o_, kind="stable")
        o_, ln_, t = o_[k], ln_[k], t[k]
    if np.any(np.diff(t) < 0):
        k = np.argsort(t, kind="stable")
        t, o_, ln_ = t[k], o_[k], ln_[k]
    return RawBlock(raw, o_, ln_, t)


def _ros1_fields(h: bytes) -> dict[str, bytes]:
    out = {}
    o, n = 0, len(h)
    while o + 4 <= n:
        ln = _u32(h, o)
        k, _, v = h[o + 4:o + 4 + ln].partition(b"=")
        out[k.decode("latin-1")] = v
        o += 4 + ln
    return out


def _ros1_chunk(raw: bytes, conns: set[int]) -> RawBlock | None:
    """The message data records of a decompressed ROS 1 chunk (runs of same-layout records taken at once)."""
    arr = np.frombuffer(raw, np.uint8)
    offs, lens, times = [], [], []
    so, sl, st = [], [], []
    pos, n = 0, len(raw)
    prev, alike = b"", 0
    t_at, conn = -1, -1
    while pos + 4 <= n:
        hlen = _u32(raw, pos)
        dlen = _u32(raw, pos + 4 + hlen)
        stride = 8 + hlen + dlen
        key = raw[pos:pos + 4 + t_at] + raw[pos + 4 + t_at + 8:pos + 8 + hlen] if t_at >= 0 else b""
        if t_at >= 0 and key[:-4] == prev[:-4]:
            alike = alike + 1 if key == prev else 0  # the same length too: a run may follow
            prev = key  # the previous message record's header but for its time: its conn and layout
            is_msg = True
        else:
            h = raw[pos + 4:pos + 4 + hlen]
            f = _ros1_fields(h)
            is_msg = f.get("op") == b"\x02"
            alike = 0
            if is_msg:
                conn = struct.unpack("<I", f["conn"])[0]
                t_at = h.find(b"time=") + 5  # in the header
                if t_at < 5 or len(f.get("time", b"")) != 8:
                    raise ValueError("a message record without a time")
                # all but the time (with the data length after it)
                prev = key = raw[pos:pos + 4 + t_at] + raw[pos + 4 + t_at + 8:pos + 8 + hlen]
            else:
                t_at = -1
        if is_msg:
            m = min((n - pos) // stride, RUN_MAX)
            if alike >= 16 and m > 1:  # a run of records of one layout: the rest taken at once
                starts = pos + np.arange(m, dtype=np.int64) * stride
                keep = np.r_[0:4 + t_at, 4 + t_at + 8:8 + hlen]
                got = arr[starts[:, None] + keep[None, :]]
                ok = (got == np.frombuffer(key, np.uint8)[None, :]).all(axis=1)
                run = int(m if ok.all() else np.argmin(ok))
                if run > 1:
                    if conn in conns:
                        starts = starts[:run]
                        tb = arr[(starts + 4 + t_at)[:, None] + np.arange(8)[None, :]].copy().view("<u4")
                        times.append(tb[:, 0].astype(np.int64) * 1_000_000_000 + tb[:, 1].astype(np.int64))
                        offs.append(starts + 8 + hlen)
                        lens.append(np.full(run, dlen, np.int64))
                    pos += run * stride
                    continue
            if conn in conns:
                sec, nsec = struct.unpack_from("<II", raw, pos + 4 + t_at)
                so.append(pos + 8 + hlen)
                sl.append(dlen)
                st.append(sec * 1_000_000_000 + nsec)
        pos += stride
    if pos != n:
        raise ValueError("a record overruns its chunk")
    return _in_order(raw, offs, lens, times, so, sl, st)


def _ros1_connections(path: Path) -> dict[int, tuple[str, str, str]]:
    """``conn -> (topic, type, md5sum)`` of a ROS 1 bag v2.0, read from its index section."""
    with open(path, "rb") as fh:
        if fh.read(13) != b"#ROSBAG V2.0\n":
            raise ValueError("not a ROS 1 bag (v2.0)")
        size = os.fstat(fh.fileno()).st_size
        h = fh.read(_u32(fh.read(4), 0))
        f = _ros1_fields(h)
        if f.get("op") != b"\x03":
            raise ValueError("no bag header record")
        index_pos = struct.unpack("<Q", f["index_pos"])[0]
        if not 13 < index_pos < size:
            raise ValueError("the bag has no index (not closed by its writer?)")
        fh.seek(index_pos)
        out: dict[int, tuple[str, str, str]] = {}
        while True:
            b = fh.read(4)
            if not b:
                return out
            h = fh.read(_u32(b, 0))
            d = fh.read(4)
            if len(d) < 4:
                raise ValueError("the index ends inside a record")
            data = fh.read(_u32(d, 0))
            f = _ros1_fields(h)
            if f.get("op") == b"\x07":
                cid = struct.unpack("<I", f["conn"])[0]
                df = _ros1_fields(data)
                out.setdefault(cid, (f["topic"].decode("utf-8", "replace"), df["type"].decode("utf-8", "replace"),
                                     df.get("md5sum", b"").decode("latin-1")))


def _ros1_scan(path: Path, conns: set[int]) -> Iterator[RawBlock | Truncated]:
    """The chunks of a ROS 1 bag (v2.0) read in order, each one block; a :class:`Truncated` at a cut."""
    with open(path, "rb") as fh:
        if fh.read(13) != b"#ROSBAG V2.0\n":
            raise Fallback("not a ROS 1 bag v2.0")
        last_max = -1
        while True:
            b = fh.read(4)
            if not b:
                return
            if len(b) < 4:
                yield Truncated("the file ends inside a record")
                return
            h = fh.read(_u32(b, 0))
            d = fh.read(4)
            if len(d) < 4:
                yield Truncated("the file ends inside a record")
                return
            dlen = _u32(d, 0)
            f = _ros1_fields(h)
            op = f.get("op")
            if op != b"\x05":
                fh.seek(dlen, 1)
                if op == b"\x04" or op == b"\x06":  # index and chunk info records: past the last chunk
                    continue
                continue
            data = fh.read(dlen)
            if len(data) < dlen:
                yield Truncated("the file ends inside a chunk")
                return
            comp = f.get("compression", b"none").decode("latin-1")
            try:
                if comp == "none":
                    raw = data
                elif comp == "lz4":
                    import lz4.frame

                    raw = lz4.frame.decompress(data)
                elif comp == "bz2":
                    import bz2

                    raw = bz2.decompress(data)
                else:
                    raise Fallback(f"chunk compression {comp!r}")
                if "size" in f and len(raw) != struct.unpack("<I", f["size"])[0]:
                    raise ValueError("chunk size")
                blk = _ros1_chunk(raw, conns)
            except (ValueError, RuntimeError, OSError, struct.error, KeyError) as exc:
                yield Truncated(f"a damaged chunk ({exc})")
                return
            if blk is None:
                continue
            if int(blk.receive_ns[0]) < last_max:
                raise Fallback("chunks overlap in time")
            last_max = int(blk.receive_ns[-1])
            yield blk


def _raw_block(datas: list[bytes], times: list[int]) -> RawBlock:
    lens = np.fromiter((len(d) for d in datas), np.int64, len(datas))
    offs = np.zeros(len(datas), np.int64)
    if len(datas) > 1:
        np.cumsum(lens[:-1], out=offs[1:])
    return RawBlock(b"".join(datas), offs, lens, np.asarray(times, np.int64))


# ---------------------------------------------------------------------------------------------- decoding
@dataclass
class Layout:
    """A message's layout: where its stamp, counts and floats are, and its joint names."""

    names: tuple[str, ...]
    counts: tuple[int, int, int]
    data_offs: tuple[int, int, int]
    count_offs: tuple[int, int, int]
    length: int
    key_idx: np.ndarray = field(repr=False, default=None)  # byte positions that must match the template


def parse_layout(b: bytes, ros1: bool) -> tuple[Layout, int, int]:
    """``(layout, sec, nsec)`` of one JointState message; ValueError (or struct.error) when it is not one
    this reader decodes (rosbags is then asked)."""
    n = len(b)
    if ros1:
        _, sec, nsec = struct.unpack_from("<III", b, 0)
        o = 12
        ln = _u32(b, o)
        o += 4 + ln
        cnt = _u32(b, o)
        o += 4
        names = []
        for _ in range(cnt):
            ln = _u32(b, o)
            if o + 4 + ln > n:
                raise ValueError("cut")
            names.append(b[o + 4:o + 4 + ln].decode("utf-8"))
            o += 4 + ln
        counts, doffs, coffs = [], [], []
        for _ in range(3):
            coffs.append(o)
            c = _u32(b, o)
            o += 4
            doffs.append(o)
            counts.append(c)
            o += 8 * c
        if o != n:
            raise ValueError("length")
        prefix_from = 12
    else:
        if b[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        sec, nsec = struct.unpack_from("<iI", b, 4)

        def al(o, a):
            return 4 + ((o - 4 + a - 1) & ~(a - 1))

        o = 12
        ln = _u32(b, o)
        if ln == 0:
            raise ValueError("empty string")
        o += 4 + ln
        o = al(o, 4)
        cnt = _u32(b, o)
        o += 4
        names = []
        for _ in range(cnt):
            o = al(o, 4)
            ln = _u32(b, o)
            if ln == 0 or o + 4 + ln > n:
                raise ValueError("string")
            names.append(b[o + 4:o + 3 + ln].decode("utf-8"))
            o += 4 + ln
        counts, doffs, coffs = [], [], []
        for _ in range(3):
            o = al(o, 4)
            coffs.append(o)
            c = _u32(b, o)
            o += 4
            if c:
                o = al(o, 8)
            doffs.append(o)
            counts.append(c)
            o += 8 * c
        if o > n or n - o > 3:  # rosbags takes up to 3 bytes of padding at the end
            raise ValueError("length")
        prefix_from = 0
    if o > n:
        raise ValueError("cut")
    key = list(range(prefix_from, 4 if not ros1 else 0)) + list(range(12, coffs[0]))
    for co in coffs:
        key.extend(range(co, co + 4))
    lay = Layout(tuple(names), tuple(counts), tuple(doffs), tuple(coffs), n, np.array(key, np.int64))
    return lay, int(sec), int(nsec)


@dataclass
class Group:
    """Messages of a block with one layout: their index in the block and their columns."""

    names: tuple[str, ...]
    idx: np.ndarray
    t_ms: np.ndarray
    fields: tuple[np.ndarray, np.ndarray, np.ndarray]  # (n, count) each


def _t_ms(sec: np.ndarray, nsec: np.ndarray, receive_ns: np.ndarray) -> np.ndarray:
    t = sec.astype(np.float64) * 1000.0 + nsec.astype(np.float64) / 1e6
    zero = t == 0.0
    if zero.any():
        t[zero] = receive_ns[zero].astype(np.float64) / 1e6
    return t


def _gather(arr: np.ndarray, offs: np.ndarray, start: int, nbytes: int) -> np.ndarray:
    """(n, nbytes) the bytes at ``offs + start``: a strided view copied when the offsets are evenly spaced."""
    if nbytes == 0:
        return np.zeros((len(offs), 0), np.uint8)
    n = len(offs)
    if n > 1:
        d = int(offs[1] - offs[0])
        if d > 0 and offs[-1] - offs[0] == d * (n - 1) and np.all(np.diff(offs) == d):
            first = int(offs[0]) + start
            if first + d * (n - 1) + nbytes <= arr.size:
                return np.ascontiguousarray(np.lib.stride_tricks.as_strided(
                    arr[first:], shape=(n, nbytes), strides=(d, 1), writeable=False))
    return arr[(offs + start)[:, None] + np.arange(nbytes)[None, :]]


def decode_block(blk: RawBlock, ros1: bool, deserialize) -> tuple[list[Group], np.ndarray]:
    """The groups of a block and the indices of its malformed messages (``deserialize(raw)``: rosbags')."""
    arr = np.frombuffer(blk.buf, np.uint8)
    n = len(blk.offs)
    todo = np.ones(n, bool)
    groups: list[Group] = []
    singles: dict[tuple, list] = {}
    malformed = []
    view = memoryview(blk.buf)
    while todo.any():
        i = int(np.argmax(todo))
        raw = bytes(view[blk.offs[i]:blk.offs[i] + blk.lens[i]])
        try:
            lay, _, _ = parse_layout(raw, ros1)
        except (ValueError, struct.error, UnicodeDecodeError):
            todo[i] = False
            one = _rosbags_one(raw, deserialize)
            if one is None:
                malformed.append(i)
            else:
                names, sec, nsec, f = one
                singles.setdefault((names, *(len(x) for x in f)), []).append((i, sec, nsec, f))
            continue
        cand = np.flatnonzero(todo & (blk.lens == lay.length))
        tmpl = np.frombuffer(raw, np.uint8)[lay.key_idx]
        if len(lay.key_idx):
            lo, hi = int(lay.key_idx.min()), int(lay.key_idx.max()) + 1
            got = _gather(arr, blk.offs[cand], lo, hi - lo)[:, lay.key_idx - lo]
            cand = cand[(got == tmpl[None, :]).all(axis=1)]
        todo[cand] = False
        offs = blk.offs[cand]
        if ros1:
            st = _gather(arr, offs, 4, 8).view("<u4")
        else:
            st = _gather(arr, offs, 4, 8)
            sec = st[:, :4].copy().view("<i4")[:, 0]
            nsec = st[:, 4:].copy().view("<u4")[:, 0]
            st = None
        if st is not None:
            sec, nsec = st[:, 0], st[:, 1]
        flds = tuple(_gather(arr, offs, lay.data_offs[k], 8 * lay.counts[k]).view("<f8").reshape(len(cand), -1)
                     for k in range(3))
        groups.append(Group(lay.names, cand, _t_ms(sec, nsec, blk.receive_ns[cand]), flds))
    for (names, *_), items in singles.items():
        idx = np.array([x[0] for x in items], np.int64)
        sec = np.array([x[1] for x in items], np.int64)
        nsec = np.array([x[2] for x in items], np.int64)
        flds = tuple(np.array([x[3][k] for x in items], np.float64).reshape(len(items), -1) for k in range(3))
        groups.append(Group(names, idx, _t_ms(sec, nsec, blk.receive_ns[idx]), flds))
    return groups, np.array(sorted(malformed), np.int64)


def _rosbags_one(raw: bytes, deserialize):
    try:
        msg = deserialize(raw)
        names = tuple(msg.name)
        st = msg.header.stamp
        f = tuple(np.asarray(x, np.float64).ravel() for x in (msg.position, msg.velocity, msg.effort))
        return names, int(st.sec), int(st.nanosec), f
    except Exception:
        return None


# ---------------------------------------------------------------------------------------------- mapping
@dataclass
class LimbBlock:
    """One block's kept records of one limb (profile limb index ``j``): times, values (n, C), message numbers."""

    j: int
    time_ms: np.ndarray
    values: np.ndarray
    nums: np.ndarray


@dataclass
class Block:
    """What a block gives: kept records per limb, skip reasons' message numbers, messages read so far."""

    limbs: list[LimbBlock]
    skips: dict[str, np.ndarray]
    n_read: int


class ColumnMapper:
    """:class:`limbwatch.bags.JointMapper`'s rules on groups of messages (state carried from block to block)."""

    def __init__(self, profile):
        from limbwatch.bags import JointMapper

        self.inner = JointMapper(profile)
        self.profile = profile
        self.last_t = np.full(len(profile.limbs), -np.inf)

    def map(self, groups: list[Group], base: int) -> tuple[list[LimbBlock], dict[str, list[np.ndarray]]]:
        L = len(self.profile.limbs)
        cands: list[list] = [[] for _ in range(L)]
        skips: dict[str, list[np.ndarray]] = {}
        for g in groups:
            layout = self.inner._layout(g.names)
            nums = base + g.idx + 1
            counts = [f.shape[1] for f in g.fields]
            for j, (jidx, fidx, named) in enumerate(layout):
                if not named:
                    continue
                if (jidx < 0).any():
                    skips.setdefault("missing_joint", []).append(nums)
                    continue
                if any(int(jidx[c]) >= counts[int(fidx[c])] for c in range(len(jidx))):
                    skips.setdefault("missing_field", []).append(nums)
                    continue
                rows = np.empty((len(nums), len(jidx)))
                for c in range(len(jidx)):
                    rows[:, c] = g.fields[int(fidx[c])][:, int(jidx[c])]
                fin = np.isfinite(rows).all(axis=1)
                if not fin.all():
                    skips.setdefault("non_finite", []).append(nums[~fin])
                cands[j].append((nums[fin], g.t_ms[fin], rows[fin]))
        out = []
        for j in range(L):
            if not cands[j]:
                continue
            nums = np.concatenate([c[0] for c in cands[j]])
            t = np.concatenate([c[1] for c in cands[j]])
            v = np.concatenate([c[2] for c in cands[j]])
            if len(cands[j]) > 1:
                k = np.argsort(nums, kind="stable")
                nums, t, v = nums[k], t[k], v[k]
            if not len(t):
                continue
            prev = np.maximum.accumulate(np.concatenate([[self.last_t[j]], t[:-1]]))
            ok = t >= prev
            if not ok.all():
                skips.setdefault("time_backwards", []).append(nums[~ok])
            self.last_t[j] = max(self.last_t[j], float(t.max()))
            if ok.any():
                out.append(LimbBlock(j, t[ok], v[ok], nums[ok]))
        return out, skips


def _deserializer(ros1: bool):
    """rosbags' deserializer of JointState, made at its first use (a typestore takes a while to build)."""
    made = []

    def deserialize(raw):
        if not made:
            made.append(_make_deserializer(ros1))
        return made[0](raw)

    return deserialize


def _make_deserializer(ros1: bool):
    from rosbags.typesys import Stores, get_typestore

    if ros1:
        ts = get_typestore(Stores.ROS1_NOETIC)
        return lambda raw: ts.deserialize_ros1(raw, JOINT_STATE)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    return lambda raw: ts.deserialize_cdr(raw, JOINT_STATE)


class ColumnReader:
    """A bag read block by block: :meth:`blocks` yields :class:`Block` items; the profile is known from the first.

    Raises :class:`Fallback` at opening (or, for a bag without an index, at its first block) when the bag is not
    one it takes."""

    def __init__(self, path: str | Path, *, profile=None, topic: str | None = None):
        from limbwatch.bags import bag_profile

        self.path = Path(path)
        self.topic = topic
        # the channels a JointState message carries (a profile's `none` channels are in no bag)
        self.profile = bag_profile(profile)
        if not self.path.exists():
            raise InputError("no such bag", path=self.path)
        self.bag = BagBlocks(self.path)
        self.conns = None
        if self.bag.connections is not None:
            from limbwatch.bags import _joint_state_connections

            class _R:
                connections = self.bag.connections

            self.conns = _joint_state_connections(_R, self.path, topic)
            if any(not c.schema_ok or c.encoding not in ("cdr", "ros1") for c in self.conns):
                raise Fallback("a JointState schema or encoding this reader does not take")
        self.mapper: ColumnMapper | None = None
        self.n_read = 0
        self.truncated_at: int | None = None

    def blocks(self) -> Iterator[Block]:
        from limbwatch.bags import bag_profile

        ros1 = self.bag.kind == "ros1"
        deserialize = _deserializer(ros1)
        if self.conns is not None:
            raw_blocks = self.bag.blocks(self.conns)
        else:  # no index: every JointState channel (of the topic, if one is given)
            raw_blocks = self._scan_unindexed()
        for blk in raw_blocks:
            if isinstance(blk, Truncated):
                self.truncated_at = self.n_read + 1
                yield Block([], {"truncated": np.array([self.n_read + 1], np.int64)}, self.n_read)
                return
            base = self.n_read
            self.n_read += len(blk.offs)
            groups, malformed = decode_block(blk, ros1, deserialize)
            skips: dict[str, list[np.ndarray]] = {}
            if len(malformed):
                skips["malformed_message"] = [base + malformed + 1]
            limbs: list[LimbBlock] = []
            if groups and self.mapper is None:
                first = min(groups, key=lambda g: int(g.idx.min()))
                self.profile = bag_profile(self.profile, first.names, where=self.path)
                self.mapper = ColumnMapper(self.profile)
            if groups:
                limbs, more = self.mapper.map(groups, base)
                for k, v in more.items():
                    skips.setdefault(k, []).extend(v)
            yield Block(limbs, {k: np.sort(np.concatenate(v)) for k, v in skips.items()}, self.n_read)

    def _scan_unindexed(self) -> Iterator[RawBlock | Truncated]:
        scan = self.bag._scans[0]
        chosen: list[str] = []

        def want(cid):
            ch = scan.channels.get(cid)
            if ch is None:
                return False
            name, senc, sdata = scan.schemas.get(ch[1], ("", "", b""))
            if self.topic is not None and ch[0] != self.topic:
                return False
            if name != JOINT_STATE:
                if self.topic is not None:
                    raise InputError(f"topic {self.topic!r} carries {name}, not {JOINT_STATE}", path=self.path)
                return False
            if ch[2] != "cdr" or senc != "ros2msg" or not _schema_fields_ok(sdata):
                raise Fallback("a JointState schema or encoding this reader does not take")
            if not chosen:
                chosen.append(ch[0])
            if ch[0] != chosen[0]:
                raise InputError(f"several {JOINT_STATE} topics ({chosen[0]}, {ch[0]}): choose one with --topic",
                                 path=self.path)
            return True

        yield from scan.blocks(want)
        if not chosen:
            from limbwatch.bags import _joint_state_connections

            class _R:
                connections = scan.connections()

            _joint_state_connections(_R, self.path, self.topic)


def read_bag_columns(path: str | Path, *, profile=None, topic: str | None = None):
    """The :class:`~limbwatch.trial.Trial` of a bag, as :func:`limbwatch.bags.read_bag` gives it (Fallback: ask
    rosbags)."""
    from limbwatch.bags import BAG_SKIP_REASONS
    from limbwatch.trial import LimbRecords, ParseReport, Trial

    reader = ColumnReader(path, profile=profile, topic=topic)
    path = reader.path
    report = ParseReport(source=str(path))
    report.skipped_by_reason.update({r: 0 for r in BAG_SKIP_REASONS if r not in report.skipped_by_reason})
    parts: dict[int, list[LimbBlock]] = {}
    for blk in reader.blocks():
        add_skips(report, blk.skips)
        for lb in blk.limbs:
            parts.setdefault(lb.j, []).append(lb)
    n = reader.n_read
    report.lines_read = n
    prof = reader.profile
    if reader.mapper is None:
        raise InputError("no JointState message could be read" if n else "the JointState topic has no messages",
                         path=path)
    check_joints(reader.mapper.inner, prof, path)
    records = {}
    for j, m in enumerate(prof.limbs):
        ps = parts.get(j)
        if ps:
            records[m.limb] = LimbRecords(np.concatenate([p.time_ms for p in ps]),
                                          np.concatenate([p.values for p in ps]),
                                          np.concatenate([p.nums for p in ps]).astype(np.int64))
    report.records_kept = sum(len(r) for r in records.values())
    if not records:
        raise InputError(f"no valid records in {n} JointState message(s)", path=path)
    return Trial(records=records, channels=prof.channels, source=str(path), report=report, motion=prof.motion,
                 limb_names={m.limb: m.name for m in prof.limbs})


def add_skips(report, skips: dict[str, np.ndarray]) -> None:
    """Count a block's skips in ``report`` (examples: the first message numbers, as one skip at a time would)."""
    from limbwatch.trial import MAX_EXAMPLES

    for reason, nums in skips.items():
        if not len(nums):
            continue
        report.skipped_by_reason[reason] = report.skipped_by_reason.get(reason, 0) + int(len(nums))
        ex = report.examples.setdefault(reason, [])
        room = MAX_EXAMPLES - len(ex)
        if room > 0:
            ex.extend(int(x) for x in nums[:room])


def check_joints(mapper, prof, path) -> None:
    missing = mapper.missing_joints()
    if missing:
        lname, role, j = missing[0]
        seen = mapper.seen
        raise InputError(f"joint {j!r} (limb {lname}, {role}) of profile {prof.name!r} is in no JointState "
                         f"message ({len(missing)} joint(s) missing; the messages name "
                         f"{', '.join(sorted(seen)[:8])}{' ...' if len(seen) > 8 else ''})", path=path)
