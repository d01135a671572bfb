"""No private module or name-mangled attribute of a dependency anywhere in src/ (issue 17).

Our own private modules (``continuum_wrench._x``, ``from . import _x``) are fine.
"""

from __future__ import annotations

import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

# ``import pkg._mod`` / ``from pkg._mod import x`` / ``from pkg import _private``
_IMPORT = re.compile(
    r"^\s*(?:import\s+(?P<imp>[\w.]+)|from\s+(?P<frm>[\w.]+)\s+import\s+(?P<names>.+))",
    re.MULTILINE,
)
_MANGLED = re.compile(r"\b_[A-Z]\w*__\w+")  # ``_Writer__statistics``


def _private_parts(module: str) -> bool:
    return any(p.startswith("_") and not p.startswith("__") for p in module.split("."))


def _offences(text: str) -> list[str]:
    out = []
    for m in _IMPORT.finditer(text):
        module = m.group("imp") or m.group("frm")
        if module.startswith(("continuum_wrench", ".")):
            continue
        names = m.group("names") or ""
        private_name = any(
            n.strip(" ()").split(" as ")[0].startswith("_") for n in names.split(",") if n.strip()
        )
        if _private_parts(module) or private_name:
            out.append(m.group(0).strip())
    out += _MANGLED.findall(text)
    return out


def test_the_checker_catches_what_it_must():
    assert _offences("from mcap_ros2._dynamic import serialize_dynamic\n")
    assert _offences("import mcap_ros2._dynamic\n")
    assert _offences("from rosbags.typesys import _private\n")
    assert _offences("x = getattr(w, '_Writer__statistics')\n")
    assert not _offences("from continuum_wrench.logging import _cdr_fast as cdr\n")
    assert not _offences("from . import _cdr_fast\nfrom mcap.reader import make_reader\n")
    assert not _offences("from __future__ import annotations\n")


def test_no_private_api_of_a_dependency_in_src():
    found = {
        str(p.relative_to(SRC)): hits
        for p in sorted(SRC.rglob("*.py"))
        if (hits := _offences(p.read_text(encoding="utf-8")))
    }
    assert found == {}
