"""What a command's plain progress lines on a non-terminal stderr look like
(continuum_wrench.progress): one line each, never a carriage return."""

from __future__ import annotations


def progress_lines(err: str, label: str) -> list[str]:
    """The progress lines of ``label`` in a captured stderr; asserts the plain form."""
    assert "\r" not in err and "\x1b[" not in err, err  # no redrawn bar off a terminal
    return [ln for ln in err.splitlines() if ln.startswith(f"{label}: ")]


def assert_progress(err: str, label: str) -> None:
    """At least one line with done/total and an ETA, and the last saying done."""
    lines = progress_lines(err, label)
    assert any("ETA " in ln and "/" in ln.split(",")[0] for ln in lines), err
    assert lines[-1].split(", ")[-1] == "done", err
