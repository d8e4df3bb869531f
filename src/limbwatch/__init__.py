"""limbwatch: detect a lost or damaged limb of a legged robot from its own joint sensors."""

from limbwatch.errors import LimbwatchError
from limbwatch.limbs import Condition, Limb

__version__ = "0.1.0"

__all__ = ["Condition", "Limb", "LimbwatchError", "__version__"]
