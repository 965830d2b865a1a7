"""Move the entries of ``equivalent.toml`` with the code they name (``make mutants`` asks).

An entry names its mutant by position (module, row, column), checked against the line's
text, so an edit above it leaves it stale. For each entry whose text no longer stands at
its row: the newest commit in which the module had that text at that row, and the line's
row now through the diff from that version to the working tree (``difflib``'s matching
blocks: a line the edit left alone keeps its place among its neighbours). A function that
moved to another module unchanged (a module split) takes its entries with it. An entry
whose line was itself changed, or whose module had no such line in any commit, stays as
it is and is printed: the mutant may be another one now, and only a run can tell.

    python test/mutation/reanchor.py [--check]

``--check`` prints what would move and exits 1 if anything would.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
TOML = HERE / "equivalent.toml"


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout


def _version(commit: str, module: str) -> list[str]:
    try:
        return _git("show", f"{commit}:{module}").splitlines()
    except subprocess.CalledProcessError:  # not in that commit
        return []


def new_row(old: list[str], new: list[str], row: int) -> int | None:
    """Where line ``row`` (1-based) of ``old`` stands in ``new``; None if it was edited."""
    matcher = difflib.SequenceMatcher(a=old, b=new, autojunk=False)
    for a, b, size in matcher.get_matching_blocks():
        if a < row <= a + size:
            return b + row - a
    return None


def _functions(lines: list[str]) -> list[tuple[str, int, int]]:
    """(name, first row, last row) of every function in a module's text, decorators in."""
    try:
        tree = ast.parse("\n".join(lines))
    except SyntaxError:
        return []
    return [(n.name, min([n.lineno, *(d.lineno for d in n.decorator_list)]), n.end_lineno)
            for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]


def moved_function(old: list[str], row: int) -> tuple[str, int] | None:
    """The module and row now of line ``row`` of ``old``, where the innermost function
    around it stands unchanged in another module of the packages."""
    around = [f for f in _functions(old) if f[1] <= row <= f[2]]
    if not around:
        return None
    name, first, last = max(around, key=lambda f: f[1])
    body = [line.strip() for line in old[first - 1:last]]
    found = []
    for path in sorted([*ROOT.glob("ehydraulic_control/**/*.py"),
                        *ROOT.glob("ehydraulic_sim/**/*.py")]):
        module = str(path.relative_to(ROOT))
        lines = path.read_text().splitlines()
        for other, a, b in _functions(lines):
            if other == name and [line.strip() for line in lines[a - 1:b]] == body:
                found.append((module, a + row - first))
    return found[0] if len(found) == 1 else None


def anchor(module: str, row: int, text: str, history: dict[str, list[str]],
           now: list[str]) -> tuple[str, int] | None:
    """The module and row of the entry's line now, found through the module's history."""
    if 0 < row <= len(now) and now[row - 1].strip() == text:
        return module, row
    if module not in history:
        history[module] = _git("log", "--format=%H", "--", module).split()
    if not history[module]:  # not committed yet: the version in HEAD is the last known
        return None
    for commit in history[module]:
        old = _version(commit, module)
        if 0 < row <= len(old) and old[row - 1].strip() == text:
            to = new_row(old, now, row)
            return (module, to) if to is not None else moved_function(old, row)
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    blocks = TOML.read_text().split("[[mutant]]")
    history: dict[str, list[str]] = {}
    moved, lost = 0, 0
    out = [blocks[0]]
    for block in blocks[1:]:
        module = re.search(r'^module = "(.*)"$', block, re.M).group(1)
        row = int(re.search(r"^row = (\d+)$", block, re.M).group(1))
        text = re.search(r'^line = "(.*)"$', block, re.M).group(1)
        text = text.replace('\\"', '"').replace("\\\\", "\\")
        path = ROOT / module
        now = path.read_text().splitlines() if path.is_file() else []
        to = anchor(module, row, text, history, now)
        if to is None:
            lost += 1
            print(f"{module}:{row}: `{text}` was edited or is gone: left for a run")
        elif to != (module, row):
            moved += 1
            print(f"{module}:{row} -> {to[0]}:{to[1]}")
            block = re.sub(r"^row = \d+$", f"row = {to[1]}", block, count=1, flags=re.M)
            block = re.sub(r'^module = ".*"$', f'module = "{to[0]}"', block, count=1,
                           flags=re.M)
        out.append(block)
    if not args.check:
        TOML.write_text("[[mutant]]".join(out))
    print(f"{moved} moved, {lost} left for a run", file=sys.stderr)
    return 1 if args.check and moved else 0


if __name__ == "__main__":
    sys.exit(main())
