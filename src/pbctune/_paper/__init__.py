"""Layer 7: the paper's Section 5 reproduced: its data, the run, the claims, figures and report."""

from ._claims import check_claims
from ._reproduce import reproduce
from ._results import GainSetResult, ReproduceResult

__all__ = ["reproduce", "ReproduceResult", "GainSetResult", "check_claims"]
