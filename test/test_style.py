"""The code's own conventions that a reader meets first (docs/style.md): every docstring
opens with one summary line of at most 80 characters, then a blank line before any detail.
Fails on a summary that runs long or wraps."""
import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parent.parent / "ins_gnss_fusion"
SUMMARY_MAX = 80


def _summary_problems(source, name):
    """(where, summary) of each docstring of ``source`` whose summary runs long or wraps."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                 ast.AsyncFunctionDef)):
            continue
        doc = ast.get_docstring(node, clean=True)
        if not doc:
            continue
        lines = doc.split("\n")
        if len(lines[0]) > SUMMARY_MAX or (len(lines) > 1 and lines[1].strip()):
            out.append((f"{name}:{getattr(node, 'name', '<module>')}", lines[0]))
    return out


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")),
                         ids=lambda p: str(p.relative_to(PKG)))
def test_every_docstring_opens_with_one_short_summary_line(path):
    assert not _summary_problems(path.read_text(encoding="utf-8"), path.name)


def test_the_check_sees_a_long_or_wrapped_summary():
    long = 'def f():\n    """' + "x" * 81 + '"""\n'
    wrapped = 'def g():\n    """A summary\n    that wraps.\n\n    Detail.\n    """\n'
    fine = 'def h():\n    """A summary.\n\n    Detail\n    over lines.\n    """\n'
    assert [w for w, _ in _summary_problems(long, "m")] == ["m:f"]
    assert [w for w, _ in _summary_problems(wrapped, "m")] == ["m:g"]
    assert _summary_problems(fine, "m") == []
