from limbwatch.limbs import Condition, Limb
from limbwatch.verdict import Gait, Verdict, recovery_gait


def test_recovery_gait_names_the_tripod_without_the_lost_limb():
    assert recovery_gait(Verdict.N) is Gait.PRONK
    assert recovery_gait(Verdict.UNKNOWN) is Gait.STAND
    for limb in Limb:
        gait = recovery_gait(Verdict.of(limb))
        assert gait.missing_limb is limb
        assert Verdict.of(Condition.of(limb)).limb is limb


def test_verdict_parse():
    assert Verdict.parse("unknown") is Verdict.UNKNOWN
    assert Verdict.parse("n") is Verdict.N and Verdict.parse("RB") is Verdict.RB
