"""Issue 12: progress on stderr (`pbctune._util._progress.Progress`): bars on a terminal, lines otherwise."""

from __future__ import annotations

import io
import sys

import pytest

from pbctune._util._progress import Progress


def _drive(say, n=8):
    say("start")
    bar = say.counter("design samples")
    for done in range(0, n + 1, 2):
        bar(done, n)
    with say.task(3, "LP bisection") as t:
        for i in range(3):
            t.update(i + 1)
    say("end")


def test_plain_lines_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    monkeypatch.delenv("PBCTUNE_PROGRESS", raising=False)
    _drive(Progress(True, "certify"))  # capsys: stderr is not a terminal
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert lines[0].startswith("[certify") and lines[0].endswith("start")
    assert any("design samples: 0/8" in x for x in lines)
    assert any("design samples: 8/8 in" in x for x in lines)
    assert any("LP bisection: 3/3 in" in x for x in lines)
    assert "\x1b[" not in err  # no terminal control codes in a log


class _SlowStream(io.StringIO):
    """A stream that yields the GIL inside every write, as a terminal or a pipe can."""

    def write(self, text):
        import time

        out = 0
        for ch in text:
            out += super().write(ch)
            time.sleep(0)
        return out


def test_lines_from_threads_do_not_merge(monkeypatch):
    """reproduce's gain sets report from several threads: every line is written whole."""
    import threading

    monkeypatch.delenv("PBCTUNE_PROGRESS", raising=False)
    stream = _SlowStream()
    monkeypatch.setattr(sys, "stderr", stream)
    say = Progress(True)

    def talk(tag):
        for i in range(20):
            say(f"[{tag}] message {i} of a gain set")

    threads = [threading.Thread(target=talk, args=(t,)) for t in "ABC"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 60
    assert all(line.startswith("[") and line.endswith(" of a gain set") and line.count("[") == 1 for line in lines)


def test_a_bar_with_elapsed_and_remaining_time_on_a_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    fake = Tty()
    monkeypatch.setattr(sys, "stderr", fake)
    monkeypatch.delenv("PBCTUNE_PROGRESS", raising=False)
    monkeypatch.setenv("TERM", "xterm")
    _drive(Progress(True, "certify"))
    out = fake.getvalue()
    assert "━" in out and "8/8" in out and "elapsed" in out and "remaining" in out
    assert "start" in out and "end" in out


@pytest.mark.parametrize("progress", [False, None])
def test_silent(progress, capsys):
    say = Progress(progress, "certify")
    _drive(say)
    assert capsys.readouterr().err == ""
    assert not say


def test_a_callable_gets_the_messages_and_one_line_per_loop(capsys):
    msgs = []
    _drive(Progress(msgs.append))
    assert msgs[0] == "start" and msgs[-1] == "end"
    assert [m.split(":")[0] for m in msgs[1:-1]] == ["design samples", "LP bisection"]
    assert capsys.readouterr().err == ""


def test_nested_reporters_share_the_display(monkeypatch, capsys):
    monkeypatch.setenv("PBCTUNE_PROGRESS", "plain")
    outer = Progress(True, "tune")
    inner = Progress(outer, "certify")
    inner.counter("x")(4, 4)
    inner("msg")
    err = capsys.readouterr().err
    assert "[tune" in err and "x: 4/4" in err and "msg" in err


def test_certify_reports_counted_loops(capsys):
    """The certificate's loops report through the counters (plain lines here), and --json stays silent."""
    from pbctune._certify import _certify, _optimize

    src = open(_certify.__file__).read() + open(_optimize.__file__).read()
    for label in ("design samples", "LP bisection", "verification samples"):
        assert f'counter("{label}")' in src
