"""Layer 8: the command line, ``pbctune`` (one module per command, shared options and model registry)."""

from ._main import build_parser, main

__all__ = ["main", "build_parser"]
