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


def test_derive_seed_is_numpys_seedsequence_and_separates_keys():
    s = derive_seed(7, 3)
    assert s == int(np.random.SeedSequence([7, 3]).generate_state(1)[0] & 0x7FFFFFFF)
    assert 0 <= s < 2**31
    assert len({derive_seed(7, k) for k in range(100)}) == 100
    assert derive_seed(7, 3) != derive_seed(3, 7)
    with pytest.raises(ValueError):
        derive_seed()
