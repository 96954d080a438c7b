"""Progress reporting on stderr for long computations (one implementation for every command).

Messages (``say("sampling ...")``) are lines on stderr. Loops that know their
total report through a *counter* (``bar = say.counter("design samples")``,
then ``bar(done, total)``, the ``progress(done, total)`` protocol of
`pbctune._certify._pointwise.pointwise` and `pbctune.simulate`) or a
``with say.task(total, "LP bisection") as t: t.update(done)`` block:

* on a terminal: a rich progress bar on stderr with the count, the elapsed
  and the remaining time;
* when stderr is not a terminal (a log file, CI): plain lines at the start,
  at every quarter and at the end;
* a user's callable: one message when the loop ends;
* silent (``progress=False``/None, the commands' ``--quiet`` and ``--json``): nothing.

``PBCTUNE_PROGRESS=bar`` or ``=plain`` forces either display.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from typing import TYPE_CHECKING, Callable, Iterator, Optional, Union

if TYPE_CHECKING:
    from rich.progress import Progress as RichProgress

__all__ = ["Progress", "ProgressArg", "PROGRESS_ENV"]

#: What the public functions accept as ``progress``: False/None (silent), True (lines and bars on stderr),
#: or a callable that receives each message.
ProgressArg = Union[bool, None, Callable[[str], object]]

#: ``bar`` or ``plain`` forces the display of counted loops (default: a bar on a terminal, else plain lines).
PROGRESS_ENV = "PBCTUNE_PROGRESS"


def _noop(done: int, total: int) -> None:
    return None


def _bar_wanted() -> bool:
    mode = os.environ.get(PROGRESS_ENV, "").strip().lower()
    if mode in ("bar", "plain"):
        return mode == "bar"
    try:
        return bool(sys.stderr.isatty()) and os.environ.get("TERM", "") != "dumb"
    except (AttributeError, ValueError):  # closed or replaced stderr
        return False


class _Task:
    """One counted loop: ``update(done, total=None)``; ``close()`` at the end (idempotent)."""

    def __init__(self, owner: "Progress", description: str, total: int):
        self.owner, self.description, self.total = owner, description, max(int(total), 1)
        self.done = 0
        self.t0 = time.perf_counter()
        self.closed = False
        self._next_quarter = 1
        self._rich = None
        if owner.fn is None and _bar_wanted():
            self._start_rich()
        elif owner.fn is None:
            owner._line(f"{description}: 0/{self.total}")

    def _start_rich(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.progress import Progress as RichProgress

        label = f"[{self.owner.label}] " if self.owner.label else ""
        self._rich = RichProgress(
            TextColumn(label + "{task.description}", markup=False),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("elapsed"),
            TimeElapsedColumn(),
            TextColumn("remaining"),
            TimeRemainingColumn(),
            console=Console(file=sys.stderr, force_terminal=True if _bar_wanted() else None),
            transient=False,
        )
        self._rich.start()
        self._id = self._rich.add_task(self.description, total=self.total)
        self.owner._live = self._rich

    def update(self, done: int, total: Optional[int] = None) -> None:
        if self.closed:
            return
        if total is not None:
            self.total = max(int(total), 1)
        self.done = min(int(done), self.total)
        if self._rich is not None:
            self._rich.update(self._id, completed=self.done, total=self.total)
        elif self.owner.fn is None:
            while self._next_quarter < 4 and self.done >= self._next_quarter * self.total / 4:
                if self.done < self.total:
                    self.owner._line(f"{self.description}: {self.done}/{self.total}")
                self._next_quarter += 1
        if self.done >= self.total:
            self.close()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        dt = time.perf_counter() - self.t0
        if self._rich is not None:
            self._rich.update(self._id, completed=self.done, total=self.total)
            self._rich.stop()
            self.owner._live = None
        else:
            self.owner._emit(f"{self.description}: {self.done}/{self.total} in {dt:.1f} s")


#: Serializes the plain lines of every reporter (messages come from several threads at once).
_WRITE_LOCK = threading.Lock()


class Progress:
    """A progress reporter built from a user's ``progress`` argument.

    Parameters
    ----------
    progress : bool, None, callable or Progress
        False or None: silent. True: one line per message on stderr, and a
        progress bar (terminal) or plain lines (otherwise) for counted loops.
        A callable: called with each message instead of printing (a counted
        loop sends one message when it ends). A `Progress`: shares its
        display (one clock and one bar for nested calls).
    label : str, optional
        Printed in front of each line with the elapsed seconds, e.g.
        ``[certify   1.2s] sampling``. Without a label the message is printed as is.

    Examples
    --------
    >>> msgs = []
    >>> say = Progress(msgs.append)
    >>> say("sampling")
    >>> bar = say.counter("design samples")
    >>> for done in (512, 1024):
    ...     bar(done, 1024)
    >>> msgs[0], msgs[1].startswith("design samples: 1024/1024 in")
    ('sampling', True)
    """

    def __init__(self, progress: ProgressArg, label: str | None = None):
        self._inner = progress if isinstance(progress, Progress) else None
        self.fn = progress if callable(progress) and self._inner is None else None
        self.on = bool(progress)
        self.label = label
        self.t0 = time.perf_counter()
        self._live: Optional[RichProgress] = None

    def __bool__(self) -> bool:
        return self.on

    def __call__(self, msg: str, end: str = "\n") -> None:
        if self._inner is not None:
            self._inner(msg, end=end)
        elif self.fn is not None:
            self.fn(msg)
        elif self.on:
            self._line(msg, end=end)

    # ------------------------------------------------------------------ output
    def _line(self, msg: str, end: str = "\n") -> None:
        if self.label:
            msg = f"[{self.label} {time.perf_counter() - self.t0:6.1f}s] {msg}"
        if self._live is not None:  # above a live bar, without breaking it
            self._live.console.print(msg, markup=False, highlight=False, end=end)
        else:
            with _WRITE_LOCK:  # one write per line: threads (reproduce's gain sets) do not interleave
                sys.stderr.write(msg + end)
                sys.stderr.flush()

    def _emit(self, msg: str) -> None:
        if self.fn is not None:
            self.fn(msg)
        else:
            self._line(msg)

    # ------------------------------------------------------------------ counted loops
    def counter(self, description: str) -> Callable[[int, int], None]:
        """A ``progress(done, total)`` callable for a loop that knows its total.

        The display starts at the first call and ends when ``done >= total``;
        a later call starts a new one (the same counter can serve several loops).
        Silent when the reporter is off.
        """
        if self._inner is not None:
            return self._inner.counter(description)
        if not self.on:
            return _noop
        state: dict = {}

        def update(done: int, total: int) -> None:
            task = state.get("task")
            if task is None or task.closed:
                task = state["task"] = _Task(self, description, total)
            task.update(done, total)

        return update

    @contextlib.contextmanager
    def task(self, total: int, description: str) -> Iterator["_Task | _NullTask"]:
        """``with say.task(total, "LP bisection") as t: ... t.update(done)``; closed on exit (also on error)."""
        if self._inner is not None:
            with self._inner.task(total, description) as t:
                yield t
            return
        if not self.on:
            yield _NullTask()
            return
        t = _Task(self, description, total)
        try:
            yield t
        finally:
            t.close()


class _NullTask:
    """The task of a silent reporter."""

    done = 0
    closed = True

    def update(self, done: int, total: Optional[int] = None) -> None:
        return None

    def close(self) -> None:
        return None
