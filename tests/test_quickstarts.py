"""Every quick start of README.md and docs/*.md runs as written.

A quick start is the code block right after a ``<!-- quickstart -->`` line (an indented
block or a fenced one). Its lines run as one bash script (``-euo pipefail``) in an empty
directory, with this interpreter's environment first on PATH (the installed package).
What must change is substituted, each substitution listed in SUBSTITUTIONS with its
reason, and each must still match the document (a changed document fails here instead of
silently running something else). The block passes when the script exits 0 and every file
it names with ``--record`` or ``--stats-json`` was written. Blocks that need hardware are
not quick starts; the README's second set-up command (``pytest``) is this test suite, not
marked.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- quickstart -->"
#: documents that must keep a quick start (removing its marker fails the test)
EXPECTED = {"README.md", "docs/teleop.md"}
#: (document, text of the block, replacement, why)
SUBSTITUTIONS: list[tuple[str, str, str, str]] = [
    (
        "README.md",
        "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && ",
        "",
        "the test runs in the environment the package is installed in",
    ),
]
TIMEOUT_S = 120.0


def quickstarts(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """(document, line number of the marker, script) of every marked block."""
    out = []
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        lines = doc.read_text(encoding="utf-8").splitlines()
        for i, line in enumerate(lines):
            if line.strip() == MARKER:
                out.append((doc.relative_to(root).as_posix(), i + 1, _block(lines, i + 1, doc)))
    return out


def _block(lines: list[str], start: int, doc: Path) -> str:
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i == len(lines):
        raise AssertionError(f"{doc}:{start}: {MARKER} is not followed by a code block")
    if lines[i].lstrip().startswith("```"):
        body = []
        for line in lines[i + 1 :]:
            if line.lstrip().startswith("```"):
                return "\n".join(body) + "\n"
            body.append(line)
        raise AssertionError(f"{doc}:{i + 1}: unterminated fenced block")
    if not lines[i].startswith("    "):
        raise AssertionError(f"{doc}:{start}: {MARKER} is not followed by a code block")
    body = []
    for line in lines[i:]:
        if line.strip() and not line.startswith("    "):
            break
        body.append(line[4:])
    return "\n".join(body).rstrip() + "\n"


def _substituted(doc: str, script: str) -> str:
    for where, text, new, _why in SUBSTITUTIONS:
        if where == doc:
            assert text in script, f"{doc}: the quick start no longer contains {text!r}"
            script = script.replace(text, new)
    return script


def test_every_expected_document_has_a_quick_start():
    assert EXPECTED <= {doc for doc, _line, _s in quickstarts()}


def test_the_extraction_reads_indented_and_fenced_blocks(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text(
        f"# x\n\n{MARKER}\n\n    echo a \\\n        b\n\n    echo c\n\ntext\n\n    not this\n"
    )
    (tmp_path / "docs" / "y.md").write_text(f"{MARKER}\n```sh\necho d\n```\n\n    no\n")
    assert quickstarts(tmp_path) == [
        ("README.md", 3, "echo a \\\n    b\n\necho c\n"),
        ("docs/y.md", 1, "echo d\n"),
    ]
    (tmp_path / "docs" / "y.md").write_text(f"{MARKER}\n\nprose, no block\n")
    with pytest.raises(AssertionError, match="not followed by a code block"):
        quickstarts(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("doc", "line", "script"), quickstarts(), ids=[f"{d}:{n}" for d, n, _s in quickstarts()]
)
def test_the_quick_start_runs_as_written(doc, line, script, tmp_path):
    script = _substituted(doc, script)
    (tmp_path / "quickstart.sh").write_text(script)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.Popen(
        ["bash", "-euo", "pipefail", "quickstart.sh"],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: a background job is ended with it
    )
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{doc}:{line}: still running after {TIMEOUT_S:g} s\n{err[-3000:]}")
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)  # what the script left running
        except ProcessLookupError:
            pass
    assert proc.returncode == 0, (
        f"{doc}:{line}: exit status {proc.returncode}\n--- stdout\n{out[-3000:]}\n"
        f"--- stderr\n{err[-3000:]}"
    )
    for name in re.findall(r"--(?:record|stats-json) (\S+)", script):
        path = tmp_path / name
        assert path.is_file() and path.stat().st_size > 0, f"{doc}:{line}: {name} not written"
