"""Progress of a sweep on stderr: a rich progress bar on a terminal, plain lines otherwise, or a callback."""

from __future__ import annotations

import sys
import time

from .._errors import InputError

__all__ = ["SweepProgress"]


class SweepProgress:
    """Reports the finished batches of a sweep.

    Parameters
    ----------
    progress : bool, None, callable or {"rich", "lines", "auto"}
        False/None: silent. True or "lines": one line per finished batch on
        stderr. "rich": a progress bar. "auto": a bar when stderr is a
        terminal, lines otherwise. A callable receives each message (a string)
        instead; an exception it raises (e.g. KeyboardInterrupt) stops the
        sweep after the batch's part is written.
    total : int
        Configurations in the sweep.
    """

    def __init__(self, progress, total: int):
        if progress == "auto":
            progress = "rich" if sys.stderr.isatty() else "lines"
        if isinstance(progress, str) and progress not in ("rich", "lines"):
            raise InputError(f"progress must be True, False, a callable, 'rich', 'lines' or 'auto'; got {progress!r}.")
        self.fn = progress if callable(progress) else None
        self.mode = "rich" if progress == "rich" else ("lines" if progress else None)
        self.total = int(total)
        self.done = 0
        self.failed = 0
        self.t0 = time.perf_counter()
        self._bar = None

    def __enter__(self):
        if self.mode == "rich" and self.fn is None:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} without a rate"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task("sweep", total=self.total, failed=0)
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def message(self, text: str) -> None:
        """One message (not a batch): printed as a line, or passed to the callback."""
        if self.fn is not None:
            self.fn(text)
        elif self.mode == "lines" or (self.mode == "rich" and self._bar is None):
            print(f"[sweep {time.perf_counter() - self.t0:7.1f}s] {text}", file=sys.stderr, flush=True)
        elif self._bar is not None:
            self._bar.console.print(f"[sweep] {text}", markup=False, highlight=False)

    def batch(self, result: dict, n_batches_left: int) -> None:
        """One finished batch."""
        k = len(result["index"])
        self.done += k
        self.failed += sum(s != "ok" for s in result["status"])
        if self._bar is not None:
            self._bar.update(self._task, advance=k, failed=self.failed)
            return
        if self.fn is None and self.mode is None:
            return
        self.message(
            f"batch {result['id']} done: {self.done}/{self.total} configurations, {self.failed} without a rate, "
            f"{n_batches_left} batches left"
        )
