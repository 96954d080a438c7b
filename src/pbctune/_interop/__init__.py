"""Layer 6: export of plants and closed loops to other tools (python-control)."""

from ._control import to_control

__all__ = ["to_control"]
