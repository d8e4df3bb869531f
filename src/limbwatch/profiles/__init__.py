"""Robot profiles: what a robot's joint log holds, as a small TOML file.

A profile names the robot's limbs and maps each to a :class:`~limbwatch.limbs.Limb`
(``LF/RF/LB/RB``), lists each limb's joints (a *role* shared by all limbs, such as
``hip``, and the joint's name in the log, such as ``FR_hip_joint``), the channels of
each role (name, unit, and the JointState field it comes from: ``position``,
``velocity`` or ``effort``; ``none`` for a channel that is in the robot's joint CSV but in no
JointState message, such as the A1's winding current: a bag has one effort per joint), the
nominal rate, and which channel tells that the robot
is in motion. A limb's channels in a :class:`~limbwatch.trial.Trial` are
``<role>_<channel>`` (``hip_q``, ``hip_dq``, ...) unless the channel says ``as``
(the Minitaur's keep the v1 log's names). A CSV log names its columns
``<limb>_<trial channel>`` (``FR_hip_q``).

Shipped: ``minitaur`` (the default: the text log's four channels), ``unitree-go1``
and ``ghost-vision60`` (12 joints each), the simulators' ``a1``, ``aliengo`` and ``b2``
(the last two with ``autodetect = false``: their joint names are Unitree's, which
``unitree-go1`` reads, so they are used when named or found as a dataset's ``profile.toml``). A user's own profile is a file path.
Bad profiles are refused with the file and the key named (:class:`ProfileError`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

from limbwatch.errors import InputError
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.trial import Channel, MotionSpec

DEFAULT_PROFILE = "minitaur"
#: The fields of a sensor_msgs/JointState message a channel can come from.
JOINT_STATE_FIELDS = ("position", "velocity", "effort")
#: A channel's ``source``: a JointState field, or ``none`` (logged in the joint CSV only; a bag has no such field).
SOURCES = (*JOINT_STATE_FIELDS, "none")

_TOP_KEYS = {"name", "description", "rate_hz", "motion", "joints", "limbs", "autodetect"}
_MOTION_KEYS = {"channel", "rms_threshold"}
_JOINT_KEYS = {"channels"}
_CHANNEL_KEYS = {"name", "as", "source", "unit", "description"}
_LIMB_KEYS = {"limb", "joints"}


class ProfileError(InputError):
    """A robot profile that cannot be used: the file and the key are named."""

    def __init__(self, message: str, *, path: str | Path | None, key: str | None = None):
        self.key = key
        super().__init__(f"{key}: {message}" if key else message, path=path)


@dataclass(frozen=True)
class ChannelSource:
    """Where one trial channel of a limb comes from: a joint's field in the log."""

    channel: Channel
    role: str  # the joint role (hip, thigh, ...)
    field: str  # position | velocity | effort | none (not in a JointState message: joint CSV only)


@dataclass(frozen=True)
class LimbMap:
    """One robot limb: its name in the log, the :class:`Limb` it is, and its joints per role."""

    name: str
    limb: Limb
    joints: tuple[tuple[str, str], ...]  # (role, joint name in the log), in the profile's role order

    def joint(self, role: str) -> str:
        return dict(self.joints)[role]


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    rate_hz: float
    motion: MotionSpec
    roles: tuple[str, ...]
    sources: tuple[ChannelSource, ...]  # per limb, in trial channel order
    limbs: tuple[LimbMap, ...]  # in array order of their Limb
    path: str | None = None
    #: Chosen from a log's joint names or CSV header alone (``autodetect = false``: only when named, or as a
    #: dataset's ``profile.toml``; for a robot whose joint names another profile reads too).
    autodetect: bool = True

    @property
    def channels(self) -> tuple[Channel, ...]:
        return tuple(s.channel for s in self.sources)

    def bag_view(self) -> Profile:
        """The profile as a JointState bag (or a live JointState stream) carries it: only the channels with a
        JointState field (``source`` other than ``none``). Itself when every channel has one."""
        if all(s.field in JOINT_STATE_FIELDS for s in self.sources):
            return self
        kept = tuple(s for s in self.sources if s.field in JOINT_STATE_FIELDS)
        return replace(self, sources=kept)

    def limb_map(self, limb: Limb) -> LimbMap:
        for m in self.limbs:
            if m.limb is limb:
                return m
        raise KeyError(limb)

    def joint_names(self) -> tuple[str, ...]:
        return tuple(j for m in self.limbs for _, j in m.joints)

    def csv_columns(self, limb: Limb) -> tuple[str, ...]:
        """The CSV columns of one limb, in trial channel order: ``<limb name>_<channel>``."""
        name = self.limb_map(limb).name
        return tuple(f"{name}_{c.name}" for c in self.channels)


def _table(v, path, key) -> Mapping:
    if not isinstance(v, Mapping):
        raise ProfileError(f"must be a table, got {type(v).__name__}", path=path, key=key)
    return v


def _unknown(d: Mapping, allowed: set[str], path, key: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        where = f"{key}.{extra[0]}" if key else extra[0]
        raise ProfileError(f"unknown key (allowed: {', '.join(sorted(allowed))})", path=path, key=where)


def _str(d: Mapping, k: str, path, key: str, *, required: bool = True, default: str = "") -> str:
    if k not in d:
        if required:
            raise ProfileError("missing", path=path, key=f"{key}.{k}" if key else k)
        return default
    v = d[k]
    if not isinstance(v, str) or not v.strip():
        raise ProfileError("must be a non-empty string", path=path, key=f"{key}.{k}" if key else k)
    return v.strip()


def parse_profile(data: Mapping, *, path: str | Path | None = None) -> Profile:
    """A :class:`Profile` from the parsed TOML ``data``; :class:`ProfileError` names the key of a problem."""
    p = str(path) if path is not None else None
    _unknown(data, _TOP_KEYS, p, "")
    name = _str(data, "name", p, "")
    rate = _positive(data.get("rate_hz"), p, "rate_hz", "(Hz)")
    per_role = _roles(_table(data.get("joints", {}), p, "joints"), p)
    roles = tuple(per_role)
    sources = tuple(s for r in roles for s in per_role[r])
    channel_names = _unique_channels(sources, p)
    maps = _limbs(_table(data.get("limbs", {}), p, "limbs"), roles, p)
    motion = _motion(_table(data.get("motion", {}), p, "motion"), channel_names, p)
    if next(s for s in sources if s.channel.name == motion.channel).field not in JOINT_STATE_FIELDS:
        raise ProfileError(f"channel {motion.channel!r} has source \"none\": a bag could not tell motion",
                           path=p, key="motion.channel")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ProfileError("must be a string", path=p, key="description")
    auto = data.get("autodetect", True)
    if not isinstance(auto, bool):
        raise ProfileError("must be true or false", path=p, key="autodetect")
    return Profile(name=name, description=desc, rate_hz=rate, motion=motion, roles=roles, sources=sources,
                   limbs=tuple(maps[lb] for lb in ARRAY_ORDER if lb in maps), path=p, autodetect=auto)


def _positive(v, path, key: str, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise ProfileError(f"must be a positive number {unit}", path=path, key=key)
    return float(v)


def _roles(joints: Mapping, path) -> dict[str, list[ChannelSource]]:
    """``[joints.<role>]``: each role's channels, in the profile's role order."""
    if not joints:
        raise ProfileError("no joint roles defined", path=path, key="joints")
    per_role: dict[str, list[ChannelSource]] = {}
    for role, jd in joints.items():
        key = f"joints.{role}"
        jd = _table(jd, path, key)
        _unknown(jd, _JOINT_KEYS, path, key)
        chans = jd.get("channels")
        if not isinstance(chans, list) or not chans:
            raise ProfileError("needs a non-empty list of channels", path=path, key=f"{key}.channels")
        per_role[role] = [_channel(role, cd, path, f"{key}.channels[{i}]") for i, cd in enumerate(chans)]
        field_of: dict[str, str] = {}
        for i, s in enumerate(per_role[role]):
            if s.field in field_of:  # a JointState message has one position, velocity and effort per joint
                raise ProfileError(f"{s.field!r} is already the source of channel {field_of[s.field]!r}: a JointState "
                                   f"message has one {s.field} per joint (a channel logged only in the joint CSV "
                                   f"says source = \"none\")", path=path, key=f"{key}.channels[{i}].source")
            if s.field in JOINT_STATE_FIELDS:
                field_of[s.field] = s.channel.name
    return per_role


def _channel(role: str, cd, path, key: str) -> ChannelSource:
    """One ``{ name, source, unit, as?, description? }`` of a role's channels."""
    cd = _table(cd, path, key)
    _unknown(cd, _CHANNEL_KEYS, path, key)
    cname = _str(cd, "name", path, key)
    field = _str(cd, "source", path, key)
    if field not in SOURCES:
        raise ProfileError(f"{field!r} is not a JointState field ({', '.join(JOINT_STATE_FIELDS)}) nor \"none\"",
                           path=path,
                           key=f"{key}.source")
    unit = _str(cd, "unit", path, key)
    trial_name = _str(cd, "as", path, key, required=False, default=f"{role}_{cname}")
    return ChannelSource(Channel(trial_name, unit, _str(cd, "description", path, key, required=False)), role, field)


def _unique_channels(sources: tuple[ChannelSource, ...], path) -> tuple[str, ...]:
    """The trial channels' names; a name given twice is refused."""
    seen: dict[str, str] = {}
    for s in sources:
        if s.channel.name in seen:
            raise ProfileError(f"channel name {s.channel.name!r} is given twice", path=path, key=f"joints.{s.role}")
        seen[s.channel.name] = s.role
    return tuple(seen)


def _limbs(limbs_t: Mapping, roles: tuple[str, ...], path) -> dict[Limb, LimbMap]:
    """``[limbs.<name>]``: each limb's :class:`Limb` and its joint of every role; a limb or a joint given twice
    is refused."""
    if not limbs_t:
        raise ProfileError("no limbs defined", path=path, key="limbs")
    maps: dict[Limb, LimbMap] = {}
    joint_owner: dict[str, str] = {}
    for lname, ld in limbs_t.items():
        key = f"limbs.{lname}"
        ld = _table(ld, path, key)
        _unknown(ld, _LIMB_KEYS, path, key)
        try:
            limb = Limb.parse(_str(ld, "limb", path, key))
        except ValueError as exc:
            raise ProfileError(str(exc), path=path, key=f"{key}.limb") from None
        if limb in maps:
            raise ProfileError(f"{limb.name} is already the limb {maps[limb].name!r}", path=path, key=f"{key}.limb")
        jt = ld.get("joints")
        if not isinstance(jt, Mapping) or not jt:
            raise ProfileError("a limb needs at least one joint", path=path, key=f"{key}.joints")
        _check_limb_joints(lname, jt, roles, joint_owner, path, key)
        maps[limb] = LimbMap(lname, limb, tuple((r, str(jt[r]).strip()) for r in roles))
    return maps


def _check_limb_joints(lname: str, jt: Mapping, roles: tuple[str, ...], joint_owner: dict[str, str], path,
                       key: str) -> None:
    """A limb's joints: known roles, names not in another limb (``joint_owner``, updated), every role there."""
    for role, jname in jt.items():
        jkey = f"{key}.joints.{role}"
        if role not in roles:
            raise ProfileError(f"unknown joint {role!r} (the profile defines {', '.join(roles)})", path=path,
                               key=jkey)
        if not isinstance(jname, str) or not jname.strip():
            raise ProfileError("must be the joint's name in the log", path=path, key=jkey)
        if jname in joint_owner:
            raise ProfileError(f"joint {jname!r} is already in limb {joint_owner[jname]!r}", path=path, key=jkey)
        joint_owner[jname] = lname
    missing = [r for r in roles if r not in jt]
    if missing:
        raise ProfileError(f"lacks the joint(s) {', '.join(missing)} every limb has", path=path,
                           key=f"{key}.joints")


def _motion(motion_t: Mapping, channel_names: tuple[str, ...], path) -> MotionSpec:
    """``[motion]``: the channel and the RMS above which the robot is in motion."""
    _unknown(motion_t, _MOTION_KEYS, path, "motion")
    mch = _str(motion_t, "channel", path, "motion")
    if mch not in channel_names:
        raise ProfileError(f"{mch!r} is not one of the channels ({', '.join(channel_names)})", path=path,
                           key="motion.channel")
    thr = _positive(motion_t.get("rms_threshold"), path, "motion.rms_threshold", "(in the channel's unit)")
    return MotionSpec(mch, thr)


def shipped_profiles() -> tuple[str, ...]:
    """The names of the profiles shipped with limbwatch."""
    files = resources.files(__package__)
    return tuple(sorted(f.name[:-5] for f in files.iterdir() if f.name.endswith(".toml")))


def detectable_profiles() -> tuple[str, ...]:
    """The shipped profiles a log's joint names or CSV header may choose (not those with ``autodetect = false``)."""
    return tuple(n for n in shipped_profiles() if load_profile(n).autodetect)


_CACHE: dict[str, Profile] = {}


def load_profile(name_or_path: str | Path | Profile | None = None) -> Profile:
    """A shipped profile by name (``minitaur``, ``unitree-go1``, ``ghost-vision60``) or a TOML file."""
    if isinstance(name_or_path, Profile):
        return name_or_path
    key = str(name_or_path if name_or_path is not None else DEFAULT_PROFILE)
    if key in _CACHE:
        return _CACHE[key]
    if key in shipped_profiles():
        res = resources.files(__package__) / f"{key}.toml"
        where, raw = f"limbwatch/profiles/{key}.toml", res.read_bytes()
    else:
        path = Path(key)
        if not path.is_file():
            raise ProfileError(f"no such profile (shipped: {', '.join(shipped_profiles())}; or give a .toml file)",
                               path=key)
        where = str(path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ProfileError(f"cannot read: {exc.strerror or exc}", path=where) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ProfileError("not UTF-8 text", path=where) from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"not valid TOML ({exc})", path=where) from None
    prof = parse_profile(data, path=where)
    _CACHE[key] = prof
    return prof


__all__ = ["DEFAULT_PROFILE", "ChannelSource", "LimbMap", "Profile", "ProfileError", "detectable_profiles",
           "load_profile",
           "parse_profile", "shipped_profiles"]
