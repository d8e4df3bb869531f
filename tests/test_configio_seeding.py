"""The shared config (de)serialiser and seed helper (issue 16: one of each)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from limbwatch.configio import config_from_dict, config_to_dict
from limbwatch.errors import ModelError
from limbwatch.seeding import derive_seed


@dataclass(frozen=True)
class _Cfg:
    rate_hz: float = 60.0
    spans_ticks: tuple[int, ...] = (6, 30)
    use_limbs: tuple[str, ...] | None = None
    name: str = "x"


def test_round_trip_restores_tuples_and_optional_tuples():
    c = _Cfg(spans_ticks=(1, 2, 3), use_limbs=("LF", "RB"))
    d = config_to_dict(c)
    assert d["spans_ticks"] == [1, 2, 3] and d["use_limbs"] == ["LF", "RB"]
    back = config_from_dict(_Cfg, d)
    assert back == c and isinstance(back.use_limbs, tuple)


def test_unknown_key_and_bad_value_are_model_errors_naming_where():
    with pytest.raises(ModelError, match="bundle.json.*unknown settings.*'speed'"):
        config_from_dict(_Cfg, {"speed": 1}, where="bundle.json")
    with pytest.raises(ModelError, match="expected an object"):
        config_from_dict(_Cfg, [1, 2], where="bundle.json")


@dataclass(frozen=True)
class _Typed:
    window_s: float = 0.25
    confirm_ticks: int = 15
    flag: bool = True
    h: float | None = None
    spans_ticks: tuple[int, ...] = (5, 30)
    levels: tuple[float | None, ...] = (1.0, None)


@pytest.mark.parametrize("key, value", [
    ("window_s", None), ("window_s", "0.25"), ("window_s", True), ("window_s", float("inf")), ("window_s", [0.25]),
    ("confirm_ticks", 15.0), ("confirm_ticks", False), ("confirm_ticks", None), ("flag", 1), ("flag", "yes"),
    ("h", "none"), ("h", float("-inf")), ("spans_ticks", [5, "30"]), ("spans_ticks", [5, None]),
    ("spans_ticks", 5), ("levels", [1.0, "x"]), ("levels", {}),
])
def test_a_value_not_of_its_declared_type_is_a_model_error_naming_the_setting(key, value):
    """A diagnoser.json or bundle.json rewritten with a null, a string or a flag where a number is declared (found by
    the re-sealed diagnoser.json fuzz: a null gate window crashed the Diagnoser deep in its gate)."""
    with pytest.raises(ModelError, match=f"diagnoser.json: {key} = .*expected"):
        config_from_dict(_Typed, {key: value}, where="diagnoser.json")


def test_values_of_the_declared_types_load_an_int_where_a_float_is_declared_too():
    c = config_from_dict(_Typed, {"window_s": 1, "confirm_ticks": 3, "flag": False, "h": 2, "spans_ticks": [1],
                                  "levels": [None, 2]})
    assert c == _Typed(window_s=1, confirm_ticks=3, flag=False, h=2, spans_ticks=(1,), levels=(None, 2))
    assert config_from_dict(_Typed, config_to_dict(_Typed())) == _Typed()


def test_derive_seed_is_numpys_seedsequence_and_separates_keys():
    s = derive_seed(7, 3)
    assert s == int(np.random.SeedSequence([7, 3]).generate_state(1)[0] & 0x7FFFFFFF)
    assert 0 <= s < 2**31
    assert len({derive_seed(7, k) for k in range(100)}) == 100
    assert derive_seed(7, 3) != derive_seed(3, 7)
    with pytest.raises(ValueError):
        derive_seed()
