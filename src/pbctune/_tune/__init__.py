"""Layer 6: tuning (Section 4): gain spaces, rate maps, sensitivities and synthesis for a prescribed rate."""

from ._defaults import RULE_OMEGA, default_gains, default_pose
from ._gain_space import DEFAULT_BOUNDS, GUIDELINE, GainSpace, gain_space
from ._rate_map import RateMap, rate_map
from ._robust_tune import RobustSynthesis, robust_synthesize
from ._search import synthesize
from ._sensitivities import Sensitivities, sensitivities
from ._synthesis import Synthesis

__all__ = [
    "RULE_OMEGA",
    "default_gains",
    "default_pose",
    "GUIDELINE",
    "DEFAULT_BOUNDS",
    "GainSpace",
    "gain_space",
    "RateMap",
    "rate_map",
    "Sensitivities",
    "sensitivities",
    "Synthesis",
    "synthesize",
    "RobustSynthesis",
    "robust_synthesize",
]
