"""Progress reporting on stderr for long computations (one implementation for every command)."""

from __future__ import annotations

import sys
import time
from typing import Callable, Union

__all__ = ["Progress", "ProgressArg"]

#: What the public functions accept as ``progress``: False/None (silent), True (lines on stderr),
#: or a callable that receives each message.
ProgressArg = Union[bool, None, Callable[[str], object]]


class Progress:
    """A progress reporter built from a user's ``progress`` argument.

    Parameters
    ----------
    progress : bool, None or callable
        False or None: silent. True: one line per message on stderr. A
        callable: called with each message instead of printing.
    label : str, optional
        Printed in front of each line with the elapsed seconds, e.g.
        ``[certify   1.2s] sampling``. Without a label the message is printed as is.
    """

    def __init__(self, progress: ProgressArg, label: str | None = None):
        self.fn = progress if callable(progress) else None
        self.on = bool(progress)
        self.label = label
        self.t0 = time.perf_counter()

    def __bool__(self) -> bool:
        return self.on

    def __call__(self, msg: str, end: str = "\n") -> None:
        if self.fn is not None:
            self.fn(msg)
        elif self.on:
            if self.label:
                msg = f"[{self.label} {time.perf_counter() - self.t0:6.1f}s] {msg}"
            print(msg, file=sys.stderr, end=end, flush=True)
