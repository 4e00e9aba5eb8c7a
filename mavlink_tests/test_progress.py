"""The progress line: shown on a terminal, silent otherwise."""

from __future__ import annotations

import io

from octo_sitl.progress import Progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal():
    out = _Tty()
    p = Progress("flying", stream=out, delay=0.0)
    p(15.0, 30.0)
    p(30.0, 30.0)
    p.close()
    text = out.getvalue()
    assert "15.00/30.00 s sim" in text and "30.00/30.00 s sim" in text
    assert text.endswith("\n") and "x real time" in text


def test_progress_silent_when_not_a_terminal():
    out = io.StringIO()
    p = Progress("flying", stream=out, delay=0.0)
    p(30.0, 30.0)
    p.close()
    assert out.getvalue() == ""


def test_progress_waits_for_its_delay():
    out = _Tty()
    p = Progress("flying", stream=out, delay=3600.0)
    p(1.0, 30.0)
    assert out.getvalue() == ""
    p(30.0, 30.0)  # a run shorter than the delay shows nothing at all
    p.close()
    assert out.getvalue() == ""
