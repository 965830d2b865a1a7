"""Mutation testing of the safety layer with cosmic-ray (``make mutants``).

For each target of ``scope.toml``: a copy of the tree under
``build/mutants/<target>/`` (the working tree is never touched), a
cosmic-ray session of the target's module, every mutant outside the
target's functions marked skipped, then ``cosmic-ray exec`` with the
target's tests (``NUMBA_DISABLE_JIT=1``: the kernels run as Python, so a
mutant needs no compilation). Survivors listed in ``equivalent.toml`` count
as equivalent: each entry is one mutant, found by its position (module,
row, column, operator) and checked against the line's text, with the reason
it behaves as the original. An entry whose text no longer stands at its row
(the code moved) or whose mutant was killed is listed as stale, with the
row where that text stands now (``reanchor.py`` moves the entries an edit moved).
Writes ``docs/mutants.md``; exits 1 when a
target kills fewer than 90 % of its mutants or leaves an unexplained survivor.

    python test/mutation/run.py [--only NAME ...] [--jobs 2] [--out docs/mutants.md]
"""

from __future__ import annotations

import argparse
import ast
import os
import shutil
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
COPIED = ("ehydraulic_control", "ehydraulic_sim", "test", "config", "launch", "resource",
          "setup.py", "setup.cfg", "package.xml")
TARGET_SCORE = 0.90
TIMEOUT_S = 120.0


@dataclass
class Survivor:
    line: int
    operator: str
    source: str
    diff: str
    reason: str = ""  # empty: not explained
    column: int = 0


@dataclass
class Outcome:
    name: str
    module: str
    total: int = 0
    killed: int = 0
    incompetent: int = 0
    survivors: list[Survivor] = field(default_factory=list)
    seconds: float = 0.0
    error: str = ""
    pending: int = 0  # not yet run (a session stopped early)
    stale: list[str] = field(default_factory=list)  # equivalent.toml entries matching nothing
    annotations: int = 0  # mutants in type annotations: equivalent by construction
    messages: int = 0  # mutants inside f-strings: message text, reported apart

    @property
    def equivalent(self) -> int:
        return sum(1 for s in self.survivors if s.reason)

    @property
    def unexplained(self) -> list[Survivor]:
        return [s for s in self.survivors if not s.reason]

    @property
    def score(self) -> float:
        """Killed share of the mutants that are not equivalent."""
        judged = self.total - self.equivalent
        return self.killed / judged if judged else 1.0

    @property
    def ok(self) -> bool:
        return (not self.error and not self.pending and self.score >= TARGET_SCORE
                and not self.unexplained)


def function_lines(source: str, names: list[str]) -> list[tuple[int, int]]:
    """Line spans (first, last) of the named functions or classes (``Class.method``)."""
    if names == ["*"]:
        return [(1, source.count("\n") + 1)]
    tree = ast.parse(source)
    spans = []
    for name in names:
        scope: list[ast.AST] = list(tree.body)
        node = None
        for part in name.split("."):
            node = next((n for n in scope if isinstance(
                n, ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef) and n.name == part),
                None)
            if node is None:
                raise SystemExit(f"mutants: {name} is not defined in the module")
            scope = list(node.body)
        first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
        spans.append((first, node.end_lineno))
    return spans


def _zones(source: str) -> tuple[list[tuple], list[tuple]]:
    """Spans ((line, col), (end_line, end_col)) of type annotations and of f-strings."""
    annotations, messages = [], []

    def span(n: ast.AST) -> tuple:
        return ((n.lineno, n.col_offset), (n.end_lineno, n.end_col_offset))

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.arg) and node.annotation is not None:
            annotations.append(span(node.annotation))
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.returns:
            annotations.append(span(node.returns))
        elif isinstance(node, ast.AnnAssign):
            annotations.append(span(node.annotation))
        elif isinstance(node, ast.JoinedStr):
            messages.append(span(node))
    return annotations, messages


def _inside(pos: tuple[int, int], spans: list[tuple]) -> bool:
    return any(a <= tuple(pos) < b for a, b in spans)


class Classifier:
    """Where a mutant lies: outside the target, in an annotation, in message text, or judged."""

    def __init__(self, source: str, functions: list[str]) -> None:
        self.spans = function_lines(source, functions)
        self.annotations, self.messages = _zones(source)

    def __call__(self, item) -> str:
        position = tuple(item.mutations[0].start_pos)
        if not any(a <= position[0] <= b for a, b in self.spans):
            return "outside"
        if _inside(position, self.annotations):
            return "annotation"  # never evaluated (from __future__ import annotations)
        if _inside(position, self.messages):
            return "message"  # the text of a message, not a decision
        return "judged"


def _copy_tree(dest: Path) -> None:
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", ".pytest_cache", "*.mcap", "mutation")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        elif src.exists():
            shutil.copy2(src, dest / name)


def _equivalents() -> list[dict]:
    path = HERE / "equivalent.toml"
    if not path.is_file():
        return []
    return tomllib.loads(path.read_text()).get("mutant", [])


def _cr(tool: str) -> str:
    exe = Path(sys.executable).parent / tool
    return str(exe) if exe.exists() else tool


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name)


def run_target(target: dict, work: Path) -> Outcome:
    """One cosmic-ray session: init, skip outside the functions, exec, read the results."""
    from cosmic_ray.work_db import use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    name, module = target["name"], target["module"]
    out = Outcome(name, module)
    start = time.monotonic()
    tree = work / _slug(name)
    _copy_tree(tree)
    tests = " ".join(target["tests"])
    config = tree / "cosmic-ray.toml"
    config.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{module}"\n'
        f"timeout = {TIMEOUT_S}\n"
        "excluded-modules = []\n"
        f'test-command = "{sys.executable} -m pytest -x -q -p no:cacheprovider '
        f'-c test/pytest.ini --rootdir test {tests}"\n'
        "[cosmic-ray.distributor]\n"
        'name = "local"\n')
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(tree))
    env.pop("EHYDRAULIC_NO_SKIP", None)
    session = tree / "session.sqlite"
    baseline = subprocess.run(
        [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-c",
         "test/pytest.ini", "--rootdir", "test", *target["tests"]],
        cwd=tree, env=env, capture_output=True, text=True)
    if baseline.returncode != 0:
        out.error = "the unmutated tests fail: " + baseline.stdout[-2000:]
        return out
    subprocess.run([_cr("cosmic-ray"), "init", str(config), str(session)], cwd=tree, env=env,
                   check=True, capture_output=True)
    classify = Classifier((tree / module).read_text(), target["functions"])
    with use_db(str(session)) as db:  # only the judged mutants run; one commit for the rest
        db.set_multiple_results(
            [item.job_id for item in db.work_items if classify(item) != "judged"],
            WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    run = subprocess.run([_cr("cosmic-ray"), "exec", str(config), str(session)], cwd=tree,
                         env=env, capture_output=True, text=True)
    if run.returncode != 0:
        out.error = f"cosmic-ray exec failed: {run.stderr[-2000:]}"
        return out
    read_results(target, tree, out)
    out.seconds = time.monotonic() - start
    return out


def read_results(target: dict, tree: Path, out: Outcome) -> Outcome:
    """Count a session's results into ``out`` (also for a session still running)."""
    from cosmic_ray.work_db import use_db
    from cosmic_ray.work_item import TestOutcome

    module = target["module"]
    source = (tree / module).read_text()
    lines = source.splitlines()
    classify = Classifier(source, target["functions"])
    equivalents = [e for e in _equivalents() if e["module"] == module]
    used: set[int] = set()
    with use_db(str(tree / "session.sqlite")) as db:
        results = {item.job_id: result for item, result in db.completed_work_items}
        for item in db.work_items:
            where = classify(item)
            if where == "annotation":
                out.annotations += 1
            elif where == "message":
                out.messages += 1
            if where != "judged":
                continue
            result = results.get(item.job_id)
            if result is None:
                out.pending += 1
                continue
            out.total += 1
            if result.test_outcome == TestOutcome.INCOMPETENT:
                out.incompetent += 1  # the mutant cannot even be imported: killed
            if result.is_killed:
                out.killed += 1
                continue
            spec = item.mutations[0]
            row, column = spec.start_pos
            text = lines[row - 1].strip()
            # two mutants of one operator at one place (a number to 1.0 and to -1.0) have
            # an entry each: an entry not yet used first
            found = [e for e in equivalents if matches(e, row, column, spec.operator_name,
                                                        text)]
            entry = next((e for e in found if id(e) not in used), found[0] if found else None)
            if entry is not None:
                used.add(id(entry))
            out.survivors.append(Survivor(row, spec.operator_name, text, result.diff or "",
                                          entry["reason"] if entry else "", column))
    out.stale = [stale_note(e, lines) for e in equivalents if id(e) not in used]
    return out


def matches(entry: dict, row: int, column: int, operator: str, text: str) -> bool:
    """Whether an equivalent.toml entry is this mutant: its position and operator, and the
    line's text there as the entry has it (so that moved code never matches)."""
    return (entry.get("row") == row and entry.get("column") == column
            and entry["operator"] == operator and entry["line"].strip() == text)


def stale_note(entry: dict, lines: list[str]) -> str:
    """Why an entry matched no survivor: the text moved (where to), or it was killed."""
    row = entry.get("row", 0)
    where = f"row {row}, column {entry.get('column', '?')}, `{entry['operator']}`"
    text = entry["line"].strip()
    now = [n for n, line in enumerate(lines, 1) if line.strip() == text]
    if not 0 < row <= len(lines) or lines[row - 1].strip() != text:
        moved = f"now at row {', '.join(map(str, now))}" if now else "no longer in the module"
        return f"{where}: `{text}` is {moved}"
    return f"{where}: `{text}`: killed now, or no such mutant at that column"


def report(outcomes: list[Outcome], command: str) -> str:
    total = sum(o.total for o in outcomes)
    killed = sum(o.killed for o in outcomes)
    lines = [
        "# Mutation testing of the safety layer",
        "",
        "Each mutant is a one-line change that cosmic-ray makes to the code (an operator,",
        "a comparison, a constant, a `break`…); the tests named in",
        "`test/mutation/scope.toml` must then fail. A mutant that survives is either",
        "killed by a new test or listed in `test/mutation/equivalent.toml` with the",
        "reason it behaves exactly as the original: one entry per mutant, found by its",
        "position (row, column, operator) and checked against the line's text, so that",
        "an entry never covers another mutant and one whose code moved is reported",
        "stale. An edit above an entry moves its line: `test/mutation/reanchor.py`",
        "follows it through the module's git history and moves the entry with it, and",
        "`make test` checks that every entry stands at its line",
        "(`test_mutation_entries.py`). Target: at least 90 % killed of the mutants that",
        "are not equivalent, in every module, and no unexplained survivor.",
        "",
        f"Made by `{command}` (cosmic-ray, the kernels as plain Python with",
        "`NUMBA_DISABLE_JIT=1`; about 50 min on 2 cores). The score is the killed share of",
        "the mutants that are not equivalent; the share of all mutants run stands beside it.",
        "",
        "Mutants inside type annotations are equivalent by construction (the modules",
        "use `from __future__ import annotations`, so annotations are never evaluated);",
        "mutants inside an f-string change the text of a message, not a decision: both",
        "are counted apart and left out of the score.",
        "",
        "| target | module | mutants run | not run | killed | equivalent | unexplained | score "
        "| killed of all run | in annotations | in message text |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        if o.error:
            lines.append(f"| {o.name} | `{o.module}` | error: {o.error.splitlines()[0]} |"
                         " | | | |")
            continue
        lines.append(f"| {o.name} | `{o.module}` | {o.total} | {o.pending} | {o.killed} | "
                     f"{o.equivalent} | {len(o.unexplained)} | {o.score * 100:.1f} % | "
                     f"{o.killed / o.total * 100 if o.total else 100:.1f} % | "
                     f"{o.annotations} | {o.messages} |")
    lines += ["", f"All targets: {killed} of {total} mutants killed.", ""]
    for o in outcomes:
        if not o.survivors:
            continue
        lines += [f"## Survivors: {o.name}", ""]
        for s in o.survivors:
            why = s.reason or "**not explained: a test is missing**"
            lines.append(f"- line {s.line}:{s.column}, `{s.operator}`: `{s.source}`: {why}")
        lines.append("")
    for o in outcomes:
        if o.stale:
            lines += [f"## Stale entries of equivalent.toml: {o.name}", "",
                      *(f"- {note}" for note in o.stale), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="targets to run")
    parser.add_argument("--jobs", type=int, default=2, help="targets run side by side")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "mutants.md")
    parser.add_argument("--work", type=Path, default=ROOT / "build" / "mutants")
    parser.add_argument("--report-only", action="store_true",
                        help="write the report from the sessions in --work, running nothing")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs {args.jobs}: must be at least 1")
    try:
        import cosmic_ray  # noqa: F401
    except ImportError:
        print("mutants: cosmic-ray is not installed (make mutants installs it)",
              file=sys.stderr)
        return 2
    targets = tomllib.loads((HERE / "scope.toml").read_text())["target"]
    if args.only:
        unknown = set(args.only) - {t["name"] for t in targets}
        if unknown:
            parser.error(f"--only: no target named {', '.join(sorted(unknown))}; the "
                         f"targets are {', '.join(t['name'] for t in targets)}")
        targets = [t for t in targets if t["name"] in args.only]
    if args.report_only:
        outcomes = []
        for t in targets:
            tree = args.work / _slug(t["name"])
            if not (tree / "session.sqlite").is_file():
                parser.error(f"--report-only: no session for {t['name']} in {args.work}")
            outcomes.append(read_results(t, tree, Outcome(t["name"], t["module"])))
    else:
        with ThreadPoolExecutor(args.jobs) as pool:
            outcomes = list(pool.map(lambda t: run_target(t, args.work), targets))
    for o in outcomes:
        state = "ok" if o.ok else "FAILS"
        detail = o.error or (f"{o.killed}/{o.total} killed, {o.pending} not run, "
                             f"{o.equivalent} equivalent, "
                             f"{len(o.unexplained)} unexplained, {o.score * 100:.1f} %, "
                             f"{o.seconds:.0f} s")
        print(f"{state:5} {o.name}: {detail}")
        for s in o.unexplained:
            print(f"      line {s.line}:{s.column} {s.operator}: {s.source}")
        for note in o.stale:
            print(f"      stale: {note}")
    if not args.only or args.report_only:
        args.out.write_text(report(outcomes, "make mutants") + "\n")
        print(f"wrote {args.out}")
    return 0 if all(o.ok for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
