"""Robot profiles: what a robot's joint log holds, as a small TOML file.

A profile names the robot's limbs and maps each to a :class:`~limbwatch.limbs.Limb`
(``LF/RF/LB/RB``), lists each limb's joints (a *role* shared by all limbs, such as
``hip``, and the joint's name in the log, such as ``FR_hip_joint``), the channels of
each role (name, unit, and the JointState field it comes from: ``position``,
``velocity`` or ``effort``), the nominal rate, and which channel tells that the robot
is in motion. A limb's channels in a :class:`~limbwatch.trial.Trial` are
``<role>_<channel>`` (``hip_q``, ``hip_dq``, ...) unless the channel says ``as``
(the Minitaur's keep the v1 log's names). A CSV log names its columns
``<limb>_<trial channel>`` (``FR_hip_q``).

Shipped: ``minitaur`` (the default: the text log's four channels), ``unitree-go1``
and ``ghost-vision60`` (12 joints each). A user's own profile is a file path.
Bad profiles are refused with the file and the key named (:class:`ProfileError`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from limbwatch.errors import InputError
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.trial import Channel, MotionSpec

DEFAULT_PROFILE = "minitaur"
SOURCES = ("position", "velocity", "effort")

_TOP_KEYS = {"name", "description", "rate_hz", "motion", "joints", "limbs"}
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
    field: str  # position | velocity | effort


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

    @property
    def channels(self) -> tuple[Channel, ...]:
        return tuple(s.channel for s in self.sources)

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
    rate = data.get("rate_hz")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0:
        raise ProfileError("must be a positive number (Hz)", path=p, key="rate_hz")
    joints = _table(data.get("joints", {}), p, "joints")
    if not joints:
        raise ProfileError("no joint roles defined", path=p, key="joints")
    roles: list[str] = []
    per_role: dict[str, list[ChannelSource]] = {}
    for role, jd in joints.items():
        key = f"joints.{role}"
        jd = _table(jd, p, key)
        _unknown(jd, _JOINT_KEYS, p, key)
        chans = jd.get("channels")
        if not isinstance(chans, list) or not chans:
            raise ProfileError("needs a non-empty list of channels", path=p, key=f"{key}.channels")
        out = []
        for i, cd in enumerate(chans):
            ckey = f"{key}.channels[{i}]"
            cd = _table(cd, p, ckey)
            _unknown(cd, _CHANNEL_KEYS, p, ckey)
            cname = _str(cd, "name", p, ckey)
            field = _str(cd, "source", p, ckey)
            if field not in SOURCES:
                raise ProfileError(f"{field!r} is not a JointState field ({', '.join(SOURCES)})", path=p,
                                   key=f"{ckey}.source")
            unit = _str(cd, "unit", p, ckey)
            trial_name = _str(cd, "as", p, ckey, required=False, default=f"{role}_{cname}")
            out.append(ChannelSource(Channel(trial_name, unit, _str(cd, "description", p, ckey, required=False)),
                                     role, field))
        roles.append(role)
        per_role[role] = out
    sources = tuple(s for r in roles for s in per_role[r])
    seen_ch: dict[str, str] = {}
    for s in sources:
        if s.channel.name in seen_ch:
            raise ProfileError(f"channel name {s.channel.name!r} is given twice", path=p,
                               key=f"joints.{s.role}")
        seen_ch[s.channel.name] = s.role
    limbs_t = _table(data.get("limbs", {}), p, "limbs")
    if not limbs_t:
        raise ProfileError("no limbs defined", path=p, key="limbs")
    maps: dict[Limb, LimbMap] = {}
    joint_owner: dict[str, str] = {}
    for lname, ld in limbs_t.items():
        key = f"limbs.{lname}"
        ld = _table(ld, p, key)
        _unknown(ld, _LIMB_KEYS, p, key)
        try:
            limb = Limb.parse(_str(ld, "limb", p, key))
        except ValueError as exc:
            raise ProfileError(str(exc), path=p, key=f"{key}.limb") from None
        if limb in maps:
            raise ProfileError(f"{limb.name} is already the limb {maps[limb].name!r}", path=p, key=f"{key}.limb")
        jt = ld.get("joints")
        if not isinstance(jt, Mapping) or not jt:
            raise ProfileError("a limb needs at least one joint", path=p, key=f"{key}.joints")
        for role, jname in jt.items():
            jkey = f"{key}.joints.{role}"
            if role not in per_role:
                raise ProfileError(f"unknown joint {role!r} (the profile defines {', '.join(roles)})", path=p,
                                   key=jkey)
            if not isinstance(jname, str) or not jname.strip():
                raise ProfileError("must be the joint's name in the log", path=p, key=jkey)
            if jname in joint_owner:
                raise ProfileError(f"joint {jname!r} is already in limb {joint_owner[jname]!r}", path=p, key=jkey)
            joint_owner[jname] = lname
        missing = [r for r in roles if r not in jt]
        if missing:
            raise ProfileError(f"lacks the joint(s) {', '.join(missing)} every limb has", path=p,
                               key=f"{key}.joints")
        maps[limb] = LimbMap(lname, limb, tuple((r, str(jt[r]).strip()) for r in roles))
    motion_t = _table(data.get("motion", {}), p, "motion")
    _unknown(motion_t, _MOTION_KEYS, p, "motion")
    mch = _str(motion_t, "channel", p, "motion")
    if mch not in seen_ch:
        raise ProfileError(f"{mch!r} is not one of the channels ({', '.join(seen_ch)})", path=p,
                           key="motion.channel")
    thr = motion_t.get("rms_threshold")
    if isinstance(thr, bool) or not isinstance(thr, (int, float)) or not thr > 0:
        raise ProfileError("must be a positive number (in the channel's unit)", path=p, key="motion.rms_threshold")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ProfileError("must be a string", path=p, key="description")
    return Profile(name=name, description=desc, rate_hz=float(rate), motion=MotionSpec(mch, float(thr)),
                   roles=tuple(roles), sources=sources,
                   limbs=tuple(maps[lb] for lb in ARRAY_ORDER if lb in maps), path=p)


def shipped_profiles() -> tuple[str, ...]:
    """The names of the profiles shipped with limbwatch."""
    files = resources.files(__package__)
    return tuple(sorted(f.name[:-5] for f in files.iterdir() if f.name.endswith(".toml")))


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


__all__ = ["DEFAULT_PROFILE", "ChannelSource", "LimbMap", "Profile", "ProfileError", "load_profile",
           "parse_profile", "shipped_profiles"]
