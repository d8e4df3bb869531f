"""Joint logs from ROS: ``sensor_msgs/msg/JointState`` in rosbag2 (sqlite3 or MCAP storage) and ROS 1 bags.

Read through ``rosbags`` (pure Python, no ROS install) and mapped by a robot profile
(:mod:`limbwatch.profiles`) onto the limbs: per message, a limb whose joints are all
named gives one record at ``header.stamp`` (the bag's receive time when the stamp is
zero), its channels taken from the fields the profile names. The records then go
through :meth:`Trial.grid` like a text log's, so gaps are counted the same way.

What is not a record is counted in the trial's :class:`~limbwatch.trial.ParseReport`
(the message number stands where a text log has its line): ``missing_joint`` (some
of a limb's joints are named, not all), ``missing_field`` (a field the profile reads
is empty or short), ``non_finite``, ``time_backwards``, ``malformed_message`` (the
message does not deserialize) and ``truncated`` (the bag ends inside a record: what
came before is kept). A bag with no JointState topic, a topic of another type, a
joint of the profile that no message names, or a bag that cannot be opened is an
:class:`~limbwatch.errors.InputError` naming the file.

:func:`write_joint_bag` writes a trial back (what ``limbwatch simulate --format rosbag2``
and the tests use): one JointState per controller time, every field of every joint
(NaN where the profile reads nothing from it, unless ``joint_fields`` gives it: the
simulator's motor angles and velocities).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError
from limbwatch.profiles import Profile, detectable_profiles, load_profile, shipped_profiles
from limbwatch.trial import LimbRecords, ParseReport, Trial

JOINT_STATE = "sensor_msgs/msg/JointState"
BAG_SUFFIXES = (".mcap", ".db3", ".bag")
#: Reasons a bag message (or part of it) is not a record, beside the text log's.
BAG_SKIP_REASONS = ("missing_joint", "missing_field", "non_finite", "time_backwards", "malformed_message",
                    "truncated")
STORAGES = ("mcap", "sqlite3", "ros1")
_FIELD = {"position": 0, "velocity": 1, "effort": 2}


#: The file suffix rosbags needs for each storage (a renamed file is read through a link of that name).
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3", "ros1": ".bag"}


def bag_kind(path: str | Path) -> str | None:
    """``rosbag2`` (a folder with ``metadata.yaml``), ``mcap``, ``sqlite3`` or ``ros1`` told by the file's magic
    bytes, whatever its name; None for anything else."""
    p = Path(path)
    if p.is_dir():
        return "rosbag2" if (p / "metadata.yaml").is_file() else None
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return None
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head.startswith(b"SQLite format 3\x00"):
        return "sqlite3"
    if head.startswith(b"#ROSBAG V"):
        return "ros1"
    return None


def is_bag(path: str | Path) -> bool:
    """A rosbag2 folder (with ``metadata.yaml``), or an MCAP, sqlite3 or ROS 1 bag file (by content)."""
    return bag_kind(path) is not None


def _require_ros(path: Path) -> None:
    """The ``[ros]`` extra's packages, or the :class:`~limbwatch.errors.MissingExtraError` naming it: every bag
    reader needs them (rosbags' ``AnyReader``; the columnar reader decodes itself but reads rosbag2 metadata and
    chunks with the extra's packages: PyYAML, lz4, zstandard come with rosbags and mcap)."""
    from limbwatch.errors import require

    require("rosbags.highlevel", "reading a ROS bag or MCAP file", path=path)
    require("mcap", "reading a ROS bag or MCAP file", path=path)


def _open_reader(path: Path):
    """rosbags' ``AnyReader`` of ``path``, open (after :func:`_require_ros`)."""
    from rosbags.highlevel import AnyReader

    kind = bag_kind(path)
    target, link_dir = path, None
    if kind in _SUFFIX and path.suffix.lower() != _SUFFIX[kind]:  # renamed: rosbags goes by the suffix
        link_dir = Path(tempfile.mkdtemp(prefix="limbwatch-bag-"))
        target = link_dir / ((path.stem or "bag") + _SUFFIX[kind])
        os.symlink(path.resolve(), target)
    try:
        reader = AnyReader([target])
        reader.open()
        reader._limbwatch_link_dir = link_dir  # removed when the reader is closed (read_bag)
    except FileNotFoundError:
        _remove(link_dir)
        raise InputError("no such bag", path=path) from None
    except Exception as exc:  # rosbags' ReaderError, AnyReaderError, sqlite3/zstd/yaml errors of a damaged bag
        _remove(link_dir)
        raise InputError(f"cannot read the bag (truncated or damaged?): {exc}", path=path) from None
    return reader


def _remove(link_dir: Path | None) -> None:
    if link_dir is not None:
        shutil.rmtree(link_dir, ignore_errors=True)


def _joint_state_connections(reader, path: Path, topic: str | None):
    conns = list(reader.connections)
    if topic is not None:
        mine = [c for c in conns if c.topic == topic]
        if not mine:
            have = sorted({c.topic for c in conns})
            raise InputError(f"no topic {topic!r} in the bag (it has {', '.join(have) or 'none'})", path=path)
        bad = [c for c in mine if c.msgtype != JOINT_STATE]
        if bad:
            raise InputError(f"topic {topic!r} carries {bad[0].msgtype}, not {JOINT_STATE}", path=path)
        return mine
    js = sorted({c.topic for c in conns if c.msgtype == JOINT_STATE})
    if not js:
        have = ", ".join(f"{c.topic} ({c.msgtype})" for c in conns) or "none"
        raise InputError(f"no {JOINT_STATE} topic in the bag (topics: {have})", path=path)
    if len(js) > 1:
        raise InputError(f"several {JOINT_STATE} topics ({', '.join(js)}): choose one with --topic", path=path)
    return [c for c in conns if c.topic == js[0]]


def detect_profile(joint_names: Sequence[str], *, where: str | Path | None = None) -> Profile:
    """The shipped profile that ``joint_names`` (the first message's) fit: all of the profile's joints are
    named, or all the names are the profile's (a message may carry some limbs only)."""
    names = set(joint_names)
    fits = []
    for n in detectable_profiles():
        joints = set(load_profile(n).joint_names())
        if names and (joints <= names or names <= joints):
            fits.append(n)
    if len(fits) == 1:
        return load_profile(fits[0])
    shown = ", ".join(sorted(names)[:8]) + (" ..." if len(names) > 8 else "")
    if not fits:
        raise InputError(f"the joints ({shown}) match no shipped profile ({', '.join(shipped_profiles())}): "
                         "give --profile FILE.toml (docs/robot-logs.md)", path=where)
    raise InputError(f"the joints fit several profiles ({', '.join(fits)}): give --profile", path=where)


def bag_profile(profile: Profile | str | Path | None, joint_names: Sequence[str] | None = None, *,
                where: str | Path | None = None) -> Profile | None:
    """The profile a bag (or a live JointState stream) is read with, as its messages carry it
    (:meth:`~limbwatch.profiles.Profile.bag_view`: the JointState channels only): ``profile`` (a name, a TOML
    file or a :class:`Profile`), else the shipped profile the first message's ``joint_names`` fit
    (:func:`detect_profile`); None while neither is known (no message yet)."""
    if profile is None:
        if joint_names is None:
            return None
        profile = detect_profile(joint_names, where=where)
    return load_profile(profile).bag_view()


def read_bag(path: str | Path, *, profile: Profile | str | None = None, topic: str | None = None,
             engine: str = "auto") -> Trial:
    """One bag's JointState topic as a :class:`Trial` (``profile`` None: detected from the joint names).

    ``engine``: ``"auto"`` (the columnar reader, :mod:`limbwatch.bagcols`, and rosbags for what it does not
    take), ``"columns"`` (that reader only: :class:`~limbwatch.bagcols.Fallback` when it cannot) or
    ``"rosbags"`` (rosbags' ``AnyReader`` and ``deserialize``, message by message: the reference)."""
    path = Path(path)
    if engine not in ("auto", "columns", "rosbags"):
        raise ValueError(f"engine must be auto, columns or rosbags, got {engine!r}")
    _require_ros(path)
    if engine != "rosbags":
        from limbwatch.bagcols import Fallback, read_bag_columns

        try:
            return read_bag_columns(path, profile=profile, topic=topic)
        except Fallback:
            if engine == "columns":
                raise
    reader = _open_reader(path)
    try:
        conns = _joint_state_connections(reader, path, topic)
        return _read_messages(reader, conns, path, profile)
    finally:
        try:
            reader.close()
        except Exception:  # a damaged bag may fail to close too; what was read stands
            pass
        _remove(getattr(reader, "_limbwatch_link_dir", None))


class JointMapper:
    """Maps JointState messages onto a profile's limbs: per message, a record per limb (or a skip reason).

    Shared by the bag reader and the streaming sources, so that a replay, a followed MCAP file and a
    batch read keep the same records.
    """

    def __init__(self, profile: Profile):
        self.profile = profile  # a bag's (bag_profile): the channels a JointState message carries
        self._layouts: dict[tuple[str, ...], list] = {}
        self.seen: set[str] = set()
        self.last_t = [-np.inf] * len(profile.limbs)

    def _layout(self, names: tuple[str, ...]) -> list:
        layout = self._layouts.get(names)
        if layout is None:
            pos = {nm: i for i, nm in enumerate(names)}
            layout = []
            for m in self.profile.limbs:
                jidx = {role: pos.get(j, -1) for role, j in m.joints}
                layout.append((np.array([jidx[s.role] for s in self.profile.sources]),
                               np.array([_FIELD[s.field] for s in self.profile.sources]),
                               any(j in pos for _, j in m.joints)))
            self._layouts[names] = layout
            self.seen.update(names)
        return layout

    def map(self, names: Sequence[str], t_ms: float, position, velocity, effort) -> list[tuple[int, object]]:
        """``(limb index, values (C,) or the skip reason)`` for each limb the message names."""
        layout = self._layout(tuple(names))
        fields = (np.asarray(position, dtype=np.float64), np.asarray(velocity, dtype=np.float64),
                  np.asarray(effort, dtype=np.float64))
        out: list[tuple[int, object]] = []
        for j, (jidx, fidx, named) in enumerate(layout):
            if not named:
                continue  # the limb is not in this message: a gap, as a missing line of a text log
            if (jidx < 0).any():
                out.append((j, "missing_joint"))
                continue
            row = np.empty(len(jidx))
            ok = True
            for c in range(len(jidx)):
                arr = fields[fidx[c]]
                if jidx[c] >= arr.shape[0]:
                    ok = False
                    break
                row[c] = arr[jidx[c]]
            if not ok:
                out.append((j, "missing_field"))
            elif not np.isfinite(row).all():
                out.append((j, "non_finite"))
            elif t_ms < self.last_t[j]:
                out.append((j, "time_backwards"))
            else:
                self.last_t[j] = t_ms
                out.append((j, row))
        return out

    def missing_joints(self) -> list[tuple[str, str, str]]:
        return [(m.name, role, j) for m in self.profile.limbs for role, j in m.joints if j not in self.seen]


def stamp_ms(msg, receive_ns: int) -> float:
    """``header.stamp`` in ms; the receive time when the stamp is zero (a driver that does not stamp)."""
    st = msg.header.stamp
    t = float(st.sec) * 1000.0 + float(st.nanosec) / 1e6
    return t if t != 0.0 else receive_ns / 1e6


def _read_messages(reader, conns, path: Path, profile) -> Trial:
    prof = bag_profile(profile)
    report = ParseReport(source=str(path))
    report.skipped_by_reason.update({r: 0 for r in BAG_SKIP_REASONS if r not in report.skipped_by_reason})
    mapper = None
    times: list[list[float]] = []
    vals: list[list[np.ndarray]] = []
    nums: list[list[int]] = []
    n = 0
    it = reader.messages(connections=conns)
    while True:
        try:
            conn, receive_ns, raw = next(it)
        except StopIteration:
            break
        except Exception:  # the bag ends inside a record (a truncated chunk or page): keep what came before
            report.skip("truncated", n + 1)
            break
        n += 1
        try:
            msg = reader.deserialize(raw, conn.msgtype)
            names = tuple(msg.name)
        except Exception:
            report.skip("malformed_message", n)
            continue
        if mapper is None:
            prof = bag_profile(prof, names, where=path)
            mapper = JointMapper(prof)
            L = len(prof.limbs)
            times, vals, nums = [[] for _ in range(L)], [[] for _ in range(L)], [[] for _ in range(L)]
        for j, got in mapper.map(names, stamp_ms(msg, receive_ns), msg.position, msg.velocity, msg.effort):
            if isinstance(got, str):
                report.skip(got, n)
            else:
                times[j].append(stamp_ms(msg, receive_ns))
                vals[j].append(got)
                nums[j].append(n)
    report.lines_read = n
    if mapper is None:
        raise InputError("no JointState message could be read" if n else "the JointState topic has no messages",
                         path=path)
    from limbwatch.bagcols import check_joints

    check_joints(mapper, prof, path)
    records = {}
    for j, m in enumerate(prof.limbs):
        if times[j]:
            records[m.limb] = LimbRecords(np.asarray(times[j]), np.vstack(vals[j]), np.asarray(nums[j], np.int64))
    report.records_kept = sum(len(r) for r in records.values())
    if not records:
        raise InputError(f"no valid records in {n} JointState message(s)", path=path)
    return Trial(records=records, channels=prof.channels, source=str(path), report=report, motion=prof.motion,
                 limb_names={m.limb: m.name for m in prof.limbs})


def list_joint_state_topics(path: str | Path) -> list[str]:
    """The JointState topics of a bag (for messages and the CLI's help)."""
    _require_ros(Path(path))
    reader = _open_reader(Path(path))
    try:
        return sorted({c.topic for c in reader.connections if c.msgtype == JOINT_STATE})
    finally:
        reader.close()


# ---------------------------------------------------------------------------------------------- writing
def _joint_field_layout(joint_fields: Trial, profile: Profile) -> list[tuple[str, int]]:
    """``(role, field index)`` of each of ``joint_fields``' channels (named ``role.field``)."""
    read = {(s.role, s.field) for s in profile.sources}
    roles = {r for m in profile.limbs for r, _ in m.joints}
    out = []
    for ch in joint_fields.channels:
        role, _, fld = ch.name.partition(".")
        if role not in roles or fld not in _FIELD:
            raise ValueError(f"joint_fields channel {ch.name!r} is not ROLE.FIELD with a joint role of profile "
                             f"{profile.name!r} ({', '.join(sorted(roles))}) and a field of {', '.join(_FIELD)}")
        if (role, fld) in read:
            raise ValueError(f"joint_fields channel {ch.name!r} is a field the profile reads (it comes from the trial)")
        out.append((role, _FIELD[fld]))
    return out


def joint_state_messages(trial: Trial, profile: Profile, joint_fields: Trial | None = None):
    """``(time_ms, names, position, velocity, effort)`` per controller time of ``trial``, in time order.

    ``joint_fields``: further fields the profile does not read, a trial whose channels are named
    ``role.field`` (``motor_alpha.position``) with a record of each limb at each time ``trial`` has one
    (the simulator's motor angles, :attr:`limbwatch.sim.engine.TrialRun.motors`); a record of ``trial`` with
    no record of ``joint_fields`` at its time is a ValueError."""
    extra = _joint_field_layout(joint_fields, profile) if joint_fields is not None else []
    extra_at: dict = {}
    if joint_fields is not None:
        for limb, rec in joint_fields.records.items():
            extra_at[limb] = {t: k for k, t in enumerate(rec.time_ms.tolist())}
    by_time: dict[float, list[tuple[int, int]]] = {}
    limb_pos = {m.limb: i for i, m in enumerate(profile.limbs)}
    for limb in trial.limbs:
        if limb not in limb_pos:
            continue
        rec = trial.records[limb]
        for k, t in enumerate(rec.time_ms.tolist()):
            by_time.setdefault(t, []).append((limb_pos[limb], k))
    ch_names = [c.name for c in trial.channels]
    idx = [ch_names.index(s.channel.name) for s in profile.sources]
    for t in sorted(by_time):
        names: list[str] = []
        fields = np.full((3, 0), np.nan)
        cols = []
        for li, k in sorted(by_time[t]):
            m = profile.limbs[li]
            row = trial.records[m.limb].values[k]
            block = np.full((3, len(m.joints)), np.nan)
            roles = [r for r, _ in m.joints]
            for s, ci in zip(profile.sources, idx, strict=True):
                block[_FIELD[s.field], roles.index(s.role)] = row[ci]
            if extra:
                k_extra = extra_at.get(m.limb, {}).get(t)
                if k_extra is None:
                    raise ValueError(f"joint_fields has no record of limb {m.name} at {t} ms")
                erow = joint_fields.records[m.limb].values[k_extra]
                for c, (role, fi) in enumerate(extra):
                    block[fi, roles.index(role)] = erow[c]
            names.extend(j for _, j in m.joints)
            cols.append(block)
        fields = np.concatenate(cols, axis=1) if cols else fields
        yield t, names, fields[0].copy(), fields[1].copy(), fields[2].copy()


def _stamp(t_ms: float) -> tuple[int, int, int]:
    ns = int(round(t_ms * 1e6))
    return ns // 1_000_000_000, ns % 1_000_000_000, ns


def write_joint_bag(trial: Trial, path: str | Path, *, profile: Profile | str | None = None,
                    storage: str = "mcap", topic: str = "/joint_states", frame_id: str = "base",
                    joint_fields: Trial | None = None) -> Path:
    """Write ``trial`` as a bag of JointState messages, atomically: rosbag2 with ``mcap`` or ``sqlite3``
    storage (a folder with ``metadata.yaml``), or a ROS 1 ``.bag`` file (``ros1``). ``joint_fields``: the
    fields the profile does not read (see :func:`joint_state_messages`); NaN without it."""
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    prof = bag_profile(load_profile(profile))  # a channel with source "none" is not written (no JointState field)
    return write_joint_state_messages(joint_state_messages(trial, prof, joint_fields), path, storage=storage,
                                      topic=topic, frame_id=frame_id)


def write_joint_state_messages(messages, path: str | Path, *, storage: str = "mcap", topic: str = "/joint_states",
                               frame_id: str = "base") -> Path:
    """Write ``messages`` (``(time_ms, names, position, velocity, effort)`` in time order, as
    :func:`joint_state_messages` yields them) as a bag, atomically (see :func:`write_joint_bag`)."""
    from rosbags.typesys import Stores, get_typestore

    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        if storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            ts = get_typestore(Stores.ROS1_NOETIC)
            target = tmpdir / path.name
            with Writer1(target) as w:
                conn = w.add_connection(topic, JOINT_STATE, typestore=ts)
                for seq, (t, names, pos, vel, eff) in enumerate(messages):
                    sec, nsec, ns = _stamp(t)
                    msg = _joint_state(ts, names, pos, vel, eff, sec, nsec, frame_id, seq=seq)
                    w.write(conn, ns, ts.serialize_ros1(msg, JOINT_STATE))
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            ts = get_typestore(Stores.ROS2_HUMBLE)
            target = tmpdir / path.name
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            with Writer2(target, version=9, storage_plugin=plugin) as w:
                conn = w.add_connection(topic, JOINT_STATE, typestore=ts)
                for t, names, pos, vel, eff in messages:
                    sec, nsec, ns = _stamp(t)
                    msg = _joint_state(ts, names, pos, vel, eff, sec, nsec, frame_id)
                    w.write(conn, ns, ts.serialize_cdr(msg, JOINT_STATE))
        _replace(target, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return path


def _joint_state(ts, names, pos, vel, eff, sec, nsec, frame_id, seq=None):
    Time = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    JointState = ts.types[JOINT_STATE]
    stamp = Time(sec=int(sec), nanosec=int(nsec))
    header = Header(seq=int(seq), stamp=stamp, frame_id=frame_id) if seq is not None else \
        Header(stamp=stamp, frame_id=frame_id)
    return JointState(header=header, name=list(names), position=pos, velocity=vel, effort=eff)


def _replace(src: Path, dst: Path) -> None:
    """Move a finished bag (file or folder) onto ``dst``; an old ``dst`` is removed only after."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old.{os.getpid()}")
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        if old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)
