"""The limbs of a quadruped and the trial conditions, as enums.

Past the parser no code uses bare ints or strings for a limb: the log's integer
(Minitaur SDK order) becomes a :class:`Limb` at the boundary.
"""

from __future__ import annotations

import enum


class Limb(enum.Enum):
    """A leg of the quadruped. The value is its index in the log (Minitaur SDK order)."""

    LF = 0
    LB = 1
    RF = 2
    RB = 3

    @property
    def code(self) -> int:
        """The integer the log uses for this limb."""
        return self.value

    @property
    def label(self) -> str:
        return self.name

    @property
    def long_name(self) -> str:
        side = "left" if self.name[0] == "L" else "right"
        end = "front" if self.name[1] == "F" else "back"
        return f"{side}-{end}"

    @classmethod
    def from_code(cls, code: int) -> Limb:
        try:
            return cls(int(code))
        except ValueError:
            raise ValueError(f"limb code {code!r} is outside 0-3") from None

    @classmethod
    def parse(cls, text: str) -> Limb:
        """A limb from its label (``LF``) or its log code (``0``)."""
        if not isinstance(text, str):  # a malformed file's value: a ValueError the reader turns into its error
            raise ValueError(f"not a limb: {text!r}")
        t = text.strip().upper()
        if t in cls.__members__:
            return cls[t]
        if t.isdigit():
            return cls.from_code(int(t))
        raise ValueError(f"unknown limb {text!r}; expected one of LF, RF, LB, RB")

    def __str__(self) -> str:
        return self.name


#: The order in which limbs are shown in tables and figures (front first, left first).
DISPLAY_ORDER: tuple[Limb, ...] = (Limb.LF, Limb.RF, Limb.LB, Limb.RB)
#: The order of the limb axis in every array: the log's codes 0..3.
ARRAY_ORDER: tuple[Limb, ...] = tuple(sorted(Limb, key=lambda limb: limb.code))


class Condition(enum.Enum):
    """The condition of a trial: intact (``N``) or the missing limb."""

    N = "N"
    LF = "LF"
    RF = "RF"
    LB = "LB"
    RB = "RB"

    @property
    def limb(self) -> Limb | None:
        """The lost limb, or ``None`` when intact."""
        return None if self is Condition.N else Limb[self.value]

    @property
    def is_intact(self) -> bool:
        return self is Condition.N

    @classmethod
    def of(cls, limb: Limb | None) -> Condition:
        return cls.N if limb is None else cls[limb.name]

    @classmethod
    def parse(cls, text: str) -> Condition:
        if not isinstance(text, str):  # a malformed file's value: a ValueError the reader turns into its error
            raise ValueError(f"not a condition: {text!r}")
        t = text.strip().upper()
        if t in ("N", "NONE", "INTACT"):
            return cls.N
        if t in cls.__members__:
            return cls[t]
        raise ValueError(f"unknown condition {text!r}; expected N, LF, RF, LB or RB")

    def __str__(self) -> str:
        return self.value


CONDITIONS: tuple[Condition, ...] = (Condition.N, Condition.LF, Condition.RF, Condition.LB, Condition.RB)


class FaultKind(enum.Enum):
    """What is wrong with a faulty limb (the condition names which limb).

    ``lost``: the limb below the hip gone (the study's fault); ``lower``: the lower leg gone,
    the upper link still there; ``locked``: one joint (motor) seized at its angle of the moment;
    ``weak``: one motor's torque limit at a fraction of its rating.
    """

    LOST = "lost"
    LOWER = "lower"
    LOCKED = "locked"
    WEAK = "weak"

    @classmethod
    def parse(cls, text: str) -> FaultKind:
        if not isinstance(text, str):  # a malformed file's value: a ValueError the reader turns into its error
            raise ValueError(f"not a fault kind: {text!r}")
        t = text.strip().lower()
        try:
            return cls(t)
        except ValueError:
            raise ValueError(f"unknown fault kind {text!r} (expected one of "
                             f"{', '.join(k.value for k in cls)})") from None

    def __str__(self) -> str:
        return self.value
