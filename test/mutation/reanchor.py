"""Move the entries of ``equivalent.toml`` with the code they name (``make mutants`` asks).

An entry names its mutant by position (module, row, column), checked against the line's
text, so an edit above it leaves it stale. For each entry whose text no longer stands at
its row: the newest commit in which the module had that text at that row, and the line's
row now through the diff from that version to the working tree (``difflib``'s matching
blocks: a line the edit left alone keeps its place among its neighbours). An entry whose
line was itself changed, or whose module had no such line in any commit, stays as it is
and is printed: the mutant may be another one now, and only a run can tell.

    python test/mutation/reanchor.py [--check]

``--check`` prints what would move and exits 1 if anything would.
"""

from __future__ import annotations

import argparse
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


def anchor(module: str, row: int, text: str, history: dict[str, list[str]],
           now: list[str]) -> int | None:
    """The row of the entry's line now, found through the module's history."""
    if 0 < row <= len(now) and now[row - 1].strip() == text:
        return row
    if module not in history:
        history[module] = _git("log", "--format=%H", "--", module).split()
    for commit in history[module]:
        old = _version(commit, module)
        if 0 < row <= len(old) and old[row - 1].strip() == text:
            return new_row(old, now, row)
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
        elif to != row:
            moved += 1
            print(f"{module}:{row} -> {to}")
            block = re.sub(r"^row = \d+$", f"row = {to}", block, count=1, flags=re.M)
        out.append(block)
    if not args.check:
        TOML.write_text("[[mutant]]".join(out))
    print(f"{moved} moved, {lost} left for a run", file=sys.stderr)
    return 1 if args.check and moved else 0


if __name__ == "__main__":
    sys.exit(main())
