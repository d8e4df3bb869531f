"""The Diagnoser's settings (:class:`DiagnoserConfig`), read by every part of it.

Saved in ``diagnoser.json`` through :mod:`limbwatch.configio` (tuples as lists). Every window, span and hold is
in seconds (a name ending in ``_s``) and follows the data's rate: :meth:`DiagnoserConfig.ticks` converts them to
ticks at a rate. A ``diagnoser.json`` written before that has them in ticks (``spans_ticks``, ...): they are read
as ticks at the rate the model was fitted at (:meth:`DiagnoserConfig.from_dict`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from limbwatch.configio import config_from_dict, config_to_dict
from limbwatch.errors import ModelError
from limbwatch.limbs import Limb

DIAGNOSER_JSON = "diagnoser.json"


#: The longest window or span a diagnoser.json may set (s): past it a window is no setting but a broken file.
MAX_WINDOW_S = 3600.0
#: The rate of data that does not say its own (gait log format v1, the Minitaur's), and of the ticks a
#: ``diagnoser.json`` written before the settings were in seconds counted in when it names no rate of its own.
DEFAULT_RATE_HZ = 60.0
#: Two rates within this share of each other are one (a log's jitter): the fitted model's ticks are used as they are.
SAME_RATE_SHARE = 0.02
#: The settings once in ticks, and their names in seconds.
TICK_SETTINGS = {"rest_ticks": "rest_s", "warmup_ticks": "warmup_s", "spans_ticks": "spans_s",
                 "confirm_ticks": "confirm_s", "presence_window_ticks": "presence_window_s",
                 "signature_window_ticks": "signature_window_s"}


def rate_or_default(rate_hz) -> float:
    """``rate_hz`` when it is a rate (finite, > 0), else :data:`DEFAULT_RATE_HZ`."""
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        return DEFAULT_RATE_HZ
    return r if np.isfinite(r) and r > 0 else DEFAULT_RATE_HZ


def same_rate(a: float | None, b: float | None) -> bool:
    """The two rates are one (either unknown counts as the same)."""
    return a is None or b is None or abs(a / b - 1.0) < SAME_RATE_SHARE


def _ticks(seconds: float, rate_hz: float, least: int = 1) -> int:
    return max(least, int(round(seconds * rate_hz)))


@dataclass(frozen=True)
class DiagnoserTicks:
    """The Diagnoser's windows, spans and holds in ticks at one rate (:meth:`DiagnoserConfig.ticks`)."""

    rate_hz: float
    spans: tuple[int, ...]
    rest: int
    warmup: int
    confirm: int
    presence_window: int
    signature_window: int


@dataclass(frozen=True)
class DiagnoserConfig:
    gate_window_s: float = 0.25
    # None: the data's own motion threshold (Grid.motion, from the robot profile; the Minitaur's 0.1 m/s
    # of extension velocity). The gate's channel is always the data's motion channel.
    gate_velocity_rms_mps: float | None = None
    steady_window_s: float = 1.0
    # The 0.25 s RMS must stay >= 0.6 x the 1 s RMS: no evidence while the robot lands to stand
    # (where the unsteady signals raised false alarms; docs/diagnosis.md). 0: off.
    steady_ratio: float = 0.6
    rest_s: float = 0.5  # a bout of motion starts after this much rest ...
    warmup_s: float = 0.0  # ... and its first warmup_s are not evidence
    evidence_clip: float = 60.0  # z is clipped to +-this before the EWMAs
    spans_s: tuple[float, ...] = (5 / 60, 0.5)  # the EWMAs' spans (5 and 30 ticks at 60 Hz)
    detection: str = "auto"  # "auto" | "learned" | "cusum_z"
    llr_k: float | None = None  # CUSUM reference of the learned llr; None: chosen by fit() from LLR_K_GRID
    llr_clip: float = 10.0  # one tick adds at most this to the learned CUSUM
    calibration_folds: int = 4  # h from out-of-fold log-likelihood ratios (folds of trials)
    z_clip: float = 12.0  # cusum_z: one wild sample adds at most z_clip - cusum_k
    cusum_k: float = 2.5  # cusum_z reference, in intact standard deviations
    cusum_h: float | None = None  # None: calibrated by fit()
    h_margin: float = 1.5
    h_min: float = 8.0
    uncalibrated_h_over_h_min: float = 4.0  # fit() with no trials: h = this x h_min (cusum_h unset)
    unknown_below: float = 0.5
    confirm_s: float = 0.25  # a limb named over this many gated seconds in a row is locked in until reset()
    # the confidence of N before any active limb has evidence, and at the alarm level (N's confidence falls from
    # 1 to it as the statistic rises to h)
    n_confidence_unseen: float = 0.5
    n_confidence_at_h: float = 0.5
    # the confidence of a verdict a rule that names one limb from its own signals locked in (rules 8-10)
    rule_confidence: float = 0.95
    min_present_share: float = 0.5
    presence_window_s: float = 1.0  # a limb with records at fewer than min_present_share of it: too poor to judge
    use_limbs: tuple[str, ...] | None = None  # restrict the evidence to these limbs (e.g. one model alone)
    classifier: str = "auto"  # "linear" (multinomial logistic regression) | "mlp" (one hidden ReLU layer)
    # | "auto": the one with fewer missed faults, better isolation, shorter delays, out of fold
    classifier_c: float = 1.0  # linear: inverse regularisation
    mlp_hidden: int = 16
    mlp_alpha: float = 1e-3
    mlp_epochs: int = 60
    max_classifier_ticks: int = 40_000
    seed: int = 0
    # The loss signature (issue 14, :mod:`.signature`): a limb unloaded and extended beyond the others at the
    # same tick, a CUSUM per limb with levels fitted per gait on the calibration trials. False: off.
    signature: bool = True
    signature_window_s: float = 0.05  # the RMS current window (3 ticks at 60 Hz), in ticks at the fit's rate
    signature_k: float = 1.0  # CUSUM reference, in units of the terms' intact percentiles
    signature_load_quantile: float = 99.9  # the load deficit is scaled by this percentile of its intact values
    signature_extension_quantile: float = 99.99  # the extension excess, by this one of its intact values
    signature_margin: float = 1.5  # h = margin x the largest intact CUSUM
    signature_current_a: float = 10.0  # the load deficit's offset (A): no deficit while every leg is unloaded
    signature_h_min: float = 0.25  # h at least this (in units of the CUSUM)
    signature_clip: float = 5.0  # one tick's term C is clipped to this
    # The joint signature (issue 13, :mod:`.joint_signature`): a limb whose knee carries no load or one of whose
    # joints does not move, against the other limbs, for data with joint channels (the A1's). False: off.
    joint_signature: bool = True
    # window and hold chosen on the A1 `paper` seed 0 calibration split (train + val) among 0.25/0.5 s x
    # 0.1/0.2/0.3 s: the most limbs named, the fewest wrong (docs/diagnosis.md, rule 9)
    joint_signature_window_s: float = 0.25  # the windowed RMS
    joint_signature_quantile: float = 0.1  # a channel's level: factor x this percentile of its intact ratios
    joint_signature_factor: float = 0.5
    joint_signature_hold_s: float = 0.1  # h at least this long at the clipped evidence
    joint_signature_margin: float = 1.5  # h at least margin x the largest intact CUSUM
    joint_signature_clip: float = 1.0  # one tick's evidence (a log of a ratio) is clipped to +-this
    # The current ceiling (issue 13, :mod:`.ceiling`): a motor whose current is cut off below its mirror's (a weak
    # motor), from the recent gated ticks, after ceiling_min_motion_s of motion. False: off.
    ceiling: bool = True
    ceiling_min_motion_s: float = 10.0
    # levels: margin x the largest intact plateau share and mirror ratio; fires after ceiling_confirm evaluations in
    # a row (every 0.5 s) with the same limb over its level. The three settings chosen together on the calibration
    # splits of the Minitaur `faults` seed 0 and the A1 `paper` seeds 0 and 1 (docs/diagnosis.md, rule 10): the most
    # weak motors named with no alarm in the held-out intact sets (the A1 `intact-hour` seed 7, each A1 seed's intact
    # trials under the other seed's levels, the Minitaur `paper` seed 0's 70 intact trials)
    ceiling_margin: float = 1.1
    ceiling_confirm: int = 20
    # the evidence forgotten at this half-life (None: since the stream began), so that a motor gone weak mid-run is
    # not diluted by its intact past
    ceiling_half_life_s: float | None = 3.0
    # the limb the ceiling names replaces one locked in by the learned isolation (the per-sample detectors, which on
    # the A1 name the weak leg's diagonal partner), never one named by rules 8-9 or told by the controller
    ceiling_over_learned: bool = True
    ceiling_bin_a: float = 0.1  # the histograms' bin
    ceiling_plateau_a: float = 0.5  # the plateau: ticks within this below the motor's 99.5th percentile
    ceiling_min_current_a: float = 2.0  # a motor whose 99.5th percentile is below this (a stump) is not judged
    ceiling_every_s: float = 0.5  # one evaluation every this much motion
    ceiling_plateau_below: float = 0.8  # plateaus count only below this x the largest intact current
    # The arbiter (issue 27, docs/diagnosis.md "The evidence arbiter"): "evidence" (the default since 2026-12-24:
    # every source gives per-limb evidence, :mod:`.arbiter` weighs them out of fold into one calibrated posterior;
    # without fault labels, the intact arbiter of ``intact_alarm``) or "rules" (the rules 1-10 above, their call
    # order the precedence: the default before, and what older model folders run)
    arbiter: str = "evidence"
    # robot_window (each limb's 1 s window distance over its own intact maximum) added after the development pools
    # (seeds 20-22, half the hour calibrating): Minitaur 8/19 -> 12/19 right, Aliengo and B2 unchanged
    evidence_sources: tuple[str, ...] = ("learned", "window", "robot_window", "loss_signature", "joint_signature",
                                         "ceiling")
    arbiter_l2: float = 1.0
    arbiter_folds: int = 4
    arbiter_loto_max_trials: int = 30  # up to this many calibration trials: leave one trial out, not the folds
    arbiter_name_above: float = 0.5
    arbiter_confirm_s: float = 0.25
    arbiter_release_s: float = 1.0
    arbiter_h_margin: float = 1.5
    arbiter_h_min_nat_s: float = 0.5
    arbiter_centre: bool = False  # the arbiter weighs each source's levels less their mean over the limbs
    # the gait the calibration trials are taken to be told, for the sources that judge only a told gait (the loss
    # signature: the pronk's quadrupedal levels): their weight is what they say when the controller tells the
    # gait (``monitor --gait pronk``, the closed loop); None: weighed not told (weight 0, as before 2026-12-24)
    arbiter_calibration_gait: str | None = "pronk"
    # labelled: the robot window's alarm (below, fitted on the calibration trials' intact windows) stands beside the
    # arbiter's test: an alarm when either rings; the limb from the posterior, else the window's own rule, else unknown.
    # On by the development pools (seeds 20-22, half the hour calibrating): B2 11/22 -> 18/22 right (lost legs 1/6 ->
    # 6/6 named), Minitaur 12 -> 13, Aliengo 19 = 19; the B2's upright intact half hour 0 -> 14 false alarms
    arbiter_window_alarm: bool = True
    # ... and only when its covariance rests on at least this many intact windows per feature (8 per channel); so
    # too the robot window among the sources (else it is left out): on bench_arbiter's development sets (the A1:
    # 92 windows for 96 features, levels from 1 trial) the alarm rang 31 times on 0.01 h of intact motion and the
    # source took the A1 21 -> 19 right, the Aliengo's confident wrong 1 -> 3; the development pools with half
    # their hour have about 60 per feature (where the source took the Minitaur 8 -> 12)
    arbiter_window_min_per_feature: float = 10.0
    # Without fault labels (:func:`~.unlabeled.calibrate_intact`): "cusum_z" (a per-limb CUSUM of z, h by a false-alarm
    # target, the limb by the slow evidence's softmax) or "robot_window" (:mod:`.intact_arbiter`: the whole robot's
    # 1 s window distance over its largest intact value, the limb by each limb's distance over its own)
    intact_alarm: str = "robot_window"
    intact_confirm_windows: int = 2  # robot_window: judged windows in a row above the level for an alarm
    intact_min_gated_share: float = 0.75  # robot_window: a window is judged when this share of it is in the gate
    intact_margin: float = 1.25  # robot_window: the level is this x the largest intact distance the fit did not see
    intact_separation: float = 2.0  # robot_window: a limb is named when its ratio is this x the runner-up's ...
    intact_name_within_s: float = 3.0  # ... at a window within this long of the alarm (judged windows); else unknown

    def __post_init__(self) -> None:
        if self.classifier not in ("auto", "mlp", "linear"):
            raise ValueError("classifier must be 'auto', 'mlp' or 'linear'")
        if self.detection not in ("auto", "learned", "cusum_z"):
            raise ValueError("detection must be 'auto', 'learned' or 'cusum_z'")
        if not self.spans_s or not min(*self.spans_s, self.presence_window_s, self.confirm_s,
                                       self.signature_window_s) > 0:
            raise ValueError("spans_s, presence_window_s, confirm_s and signature_window_s must be > 0")
        if not (self.rest_s >= 0 and self.warmup_s >= 0):
            raise ValueError("rest_s and warmup_s must be >= 0")
        if not 0 <= self.min_present_share <= 1 or not 0 <= self.unknown_below <= 1:
            raise ValueError("min_present_share and unknown_below must be in [0, 1]")
        if not all(0 <= c <= 1 for c in (self.n_confidence_unseen, self.n_confidence_at_h, self.rule_confidence)):
            raise ValueError("n_confidence_unseen, n_confidence_at_h and rule_confidence must be in [0, 1]")
        if not self.uncalibrated_h_over_h_min > 0:
            raise ValueError("uncalibrated_h_over_h_min must be > 0")
        if self.arbiter not in ("rules", "evidence"):
            raise ValueError("arbiter must be 'rules' or 'evidence'")
        if self.arbiter_calibration_gait is not None:
            from limbwatch.verdict import Gait

            if self.arbiter_calibration_gait not in {g.value for g in Gait}:
                raise ValueError(f"arbiter_calibration_gait must be None or a gait: {sorted(g.value for g in Gait)}")
        if self.intact_alarm not in ("cusum_z", "robot_window"):
            raise ValueError("intact_alarm must be 'cusum_z' or 'robot_window'")
        if self.intact_confirm_windows < 1 or not self.intact_separation >= 1 or not self.intact_name_within_s > 0:
            raise ValueError("intact_confirm_windows must be >= 1, intact_separation >= 1, intact_name_within_s > 0")
        bad = set(self.evidence_sources) - {"learned", "window", "window_class", "robot_window", "loss_signature",
                                            "joint_signature", "ceiling"}
        if bad:
            raise ValueError(f"unknown evidence source(s) {sorted(bad)}")
        if self.use_limbs is not None:
            for n in self.use_limbs:
                Limb.parse(n)

    @staticmethod
    def settings(part) -> dict:
        """A part's settings (:meth:`part`) as keyword arguments of its test: every field but the switch ``on``."""
        return {f.name: getattr(part, f.name) for f in fields(part) if f.name != "on"}

    @property
    def n_features(self) -> int:
        """The length of the evidence feature vector: 4 limbs x the EWMA spans."""
        return 4 * len(self.spans_s)

    def ticks(self, rate_hz: float) -> DiagnoserTicks:
        """The windows, spans and holds in ticks at ``rate_hz`` (each at least one tick; rest and warm-up may be 0)."""
        r = rate_or_default(rate_hz)
        return DiagnoserTicks(r, tuple(_ticks(s, r) for s in self.spans_s), _ticks(self.rest_s, r, 0),
                              _ticks(self.warmup_s, r, 0), _ticks(self.confirm_s, r),
                              _ticks(self.presence_window_s, r), _ticks(self.signature_window_s, r))

    def part(self, cls: type, prefix: str):
        """The settings of one part as its own frozen dataclass ``cls``: each field ``name`` of ``cls`` is this
        config's ``prefix + name`` (``on``: the switch named ``prefix`` without its trailing ``_``)."""
        return cls(**{f.name: getattr(self, prefix.rstrip("_") if f.name == "on" else prefix + f.name)
                      for f in fields(cls)})

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping, *, ticks_rate_hz: float = DEFAULT_RATE_HZ) -> DiagnoserConfig:
        """The settings of a ``diagnoser.json``; unknown or bad ones are a :class:`ModelError`. The settings once
        in ticks (``spans_ticks``, ...; :data:`TICK_SETTINGS`) are read as ticks at ``ticks_rate_hz``."""
        if not isinstance(d, Mapping):
            raise ModelError(f"{DIAGNOSER_JSON}: expected an object, got {type(d).__name__}")
        config = config_from_dict(cls, _seconds_of_ticks(d, ticks_rate_hz), where=DIAGNOSER_JSON)
        for f in fields(config):  # a window or span in seconds: finite, >= 0, at most an hour
            v = getattr(config, f.name)
            for x in v if isinstance(v, tuple) else (v,):
                if f.name.endswith("_s") and isinstance(x, (int, float)) and not isinstance(x, bool) \
                        and not 0.0 <= float(x) <= MAX_WINDOW_S:
                    raise ModelError(f"{DIAGNOSER_JSON}: {f.name} = {v!r}: a time in seconds must be in "
                                     f"[0, {MAX_WINDOW_S:.0f}]")
        return config


def _seconds_of_ticks(d: Mapping, rate_hz: float) -> Mapping:
    """``d`` with each setting once in ticks (:data:`TICK_SETTINGS`) turned into its setting in seconds."""
    if not any(k in d for k in TICK_SETTINGS):
        return d
    out = dict(d)
    for old, new in TICK_SETTINGS.items():
        if old not in out:
            continue
        v = out.pop(old)
        if new in out:
            raise ModelError(f"{DIAGNOSER_JSON}: both {old} and {new} are set")
        try:
            if isinstance(v, bool) or (isinstance(v, list) and any(isinstance(x, bool) for x in v)):
                raise TypeError
            out[new] = [float(x) / rate_hz for x in v] if isinstance(v, list) else float(v) / rate_hz
        except (TypeError, ValueError):
            raise ModelError(f"{DIAGNOSER_JSON}: {old} = {v!r}: expected a number of ticks") from None
        secs = out[new] if isinstance(out[new], list) else [out[new]]
        if not all(0.0 <= x <= MAX_WINDOW_S for x in secs):  # NaN fails too
            raise ModelError(f"{DIAGNOSER_JSON}: {old} = {v!r}: at {rate_hz:g} Hz that is not a time in "
                             f"[0, {MAX_WINDOW_S:.0f}] s")
    return out


def _parse_value(text: str, hint, key: str):
    """One ``KEY=VALUE``'s value as the type ``hint`` of its field (``none`` for an optional one)."""
    import types
    import typing

    t = text.strip()
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and t.lower() in ("none", "null", ""):
            return None
        inner = [a for a in args if a is not type(None)]
        return _parse_value(t, inner[0], key)
    if origin is tuple:
        item = args[0] if args else str
        return tuple(_parse_value(p, item, key) for p in t.split(",") if p.strip())
    if hint is bool:
        if t.lower() in ("true", "1", "yes", "on"):
            return True
        if t.lower() in ("false", "0", "no", "off"):
            return False
        raise ValueError(f"{key}: expected true or false, got {text!r}")
    if hint is int:
        return int(t)
    if hint is float:
        return float(t)
    return t


def diagnoser_config_with(options, base: DiagnoserConfig | None = None) -> DiagnoserConfig:
    """``base`` (the defaults when None) with the fields named by ``options`` set: ``KEY=VALUE`` strings (the CLI's
    ``--diagnoser-option``) or a mapping of name to text. Values are read as the field's type (``none`` for an
    optional field, comma-separated for a tuple). An unknown key or a bad value is an :class:`InputError`."""
    import dataclasses
    import typing

    from limbwatch.errors import InputError

    base = base if base is not None else DiagnoserConfig()
    pairs = list(options.items()) if isinstance(options, Mapping) else []
    if not isinstance(options, Mapping):
        for o in options:
            key, sep, value = str(o).partition("=")
            if not sep or not key.strip():
                raise InputError(f"--diagnoser-option {o!r}: expected KEY=VALUE")
            pairs.append((key.strip(), value))
    hints = typing.get_type_hints(DiagnoserConfig)
    names = [f.name for f in dataclasses.fields(DiagnoserConfig)]
    changes = {}
    for key, value in pairs:
        if key in TICK_SETTINGS:
            raise InputError(f"--diagnoser-option {key}: that setting is {TICK_SETTINGS[key]} now, in seconds")
        if key not in names:
            raise InputError(f"--diagnoser-option: DiagnoserConfig has no setting {key!r} (it has {', '.join(names)})")
        try:
            changes[key] = _parse_value(str(value), hints[key], key)
        except ValueError as exc:
            raise InputError(f"--diagnoser-option {key}={value}: {exc}") from None
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as exc:
        raise InputError(f"--diagnoser-option: {exc}") from None


__all__ = ["DIAGNOSER_JSON", "DiagnoserConfig", "diagnoser_config_with"]
