import pytest

from limbwatch.limbs import ARRAY_ORDER, DISPLAY_ORDER, Condition, Limb


def test_codes_follow_the_sdk_order():
    assert [limb.code for limb in ARRAY_ORDER] == [0, 1, 2, 3]
    assert [limb.name for limb in ARRAY_ORDER] == ["LF", "LB", "RF", "RB"]
    assert [limb.name for limb in DISPLAY_ORDER] == ["LF", "RF", "LB", "RB"]


def test_parse_and_conditions():
    assert Limb.parse("rf") is Limb.RF
    assert Limb.parse("3") is Limb.RB
    assert Condition.parse("N").limb is None
    assert Condition.parse("lb").limb is Limb.LB
    assert Condition.of(Limb.LF) is Condition.LF
    with pytest.raises(ValueError, match="outside 0-3"):
        Limb.from_code(4)
    with pytest.raises(ValueError, match="unknown condition"):
        Condition.parse("XX")
