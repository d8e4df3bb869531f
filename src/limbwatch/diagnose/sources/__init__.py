"""Evidence sources with one contract (:mod:`.base`), one module each; the arbiter (:mod:`..arbiter`) weighs
them. ``SOURCES`` maps a name to its class; ``WEIGHED`` are the ones the arbiter fits a weight for (the gait is
hard evidence with a documented precedence, the kind stage labels the kind, not the limb)."""

from limbwatch.diagnose.sources.base import EvidenceSource, Run
from limbwatch.diagnose.sources.ceiling import CeilingSource
from limbwatch.diagnose.sources.gait import GaitSource
from limbwatch.diagnose.sources.joint_signature import JointSignatureSource
from limbwatch.diagnose.sources.kind import KindSource
from limbwatch.diagnose.sources.learned import LearnedSource
from limbwatch.diagnose.sources.loss_signature import LossSignatureSource
from limbwatch.diagnose.sources.robot_window import RobotWindowSource
from limbwatch.diagnose.sources.window import WindowSource
from limbwatch.diagnose.sources.window_class import WindowClassSource

SOURCES = {c.name: c for c in (LearnedSource, WindowSource, WindowClassSource, LossSignatureSource,
                               JointSignatureSource, CeilingSource, GaitSource, KindSource, RobotWindowSource)}
WEIGHED = ("learned", "window", "window_class", "robot_window", "loss_signature", "joint_signature", "ceiling")

__all__ = ["SOURCES", "WEIGHED", "EvidenceSource", "Run"]
