"""Which published benchmark results still describe the code: each results file against the commit it names.

Every ``benchmarks/results/*.json`` records the commit it ran from. A figure is *current* while nothing the
benchmark runs has changed since: the package code (``abc_memory``, ``runtime``, ``flows``, ``robo_abc``),
the shared benchmark helpers and the benchmark's own script. Edits that leave a Python file's syntax tree
unchanged once docstrings are dropped (comments, docstrings, formatting), and edits to a SQL file's ``--``
comments, do not count; any other change does, even one meant to keep behaviour (a refactor behind a switch
that is off), since only a rerun shows that it did.

    python tools/bench_status.py            # a Markdown table, one row per results file
    python tools/bench_status.py --stale    # ... and exit 1 when any file is stale

Run it before quoting a figure, and rerun the stale rows' commands (the Makefile's ``bench`` target lists
them) before a release.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
#: what every benchmark runs besides its own script
SHARED = ["abc_memory", "runtime", "flows", "robo_abc", "benchmarks/support"]


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout


def script_of(path: Path, data: dict) -> str:
    """The benchmark script that wrote ``path`` (its ``benchmark`` field, else the file name less its suffixes)."""
    name = data.get("benchmark") if isinstance(data.get("benchmark"), str) else None
    if not name:
        name = re.sub(r"(_seed\d+|_builtin|_quick)+$", "", path.stem)
    return f"benchmarks/{name}.py"


def _tree(src: str) -> str | None:
    """The syntax tree of ``src`` without docstrings (None: not valid Python)."""
    try:
        tree = ast.parse(src)
    except SyntaxError:
        return None
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def _sql_code(src: str) -> str:
    """SQL without its ``--`` comments and blank lines (a view's text is its code; its comments are not)."""
    lines = (line.split("--", 1)[0].rstrip() for line in src.splitlines())
    return "\n".join(line for line in lines if line)


def _same_code(name: str, old: str, new: str) -> bool:
    """Whether two versions of file ``name`` differ only in comments, docstrings or layout."""
    if name.endswith(".py"):
        return _tree(old) is not None and _tree(old) == _tree(new)
    if name.endswith(".sql"):
        return _sql_code(old) == _sql_code(new)
    return False


def _show(commit: str, name: str) -> str | None:
    try:
        return git("show", f"{commit}:{name}")
    except subprocess.CalledProcessError:
        return None  # the file does not exist at that commit


def code_changes(commit: str, paths: list[str], head: str = "HEAD") -> list[str]:
    """Files under ``paths`` whose code differs between ``commit`` and ``head`` (comment-only edits left out)."""
    names = [n for n in git("diff", "--name-only", commit, head, "--", *paths).splitlines() if n]
    changed = []
    for name in names:
        old, new = _show(commit, name), _show(head, name)
        if old is not None and new is not None and _same_code(name, old, new):
            continue
        changed.append(name)
    return changed


def status(path: Path) -> dict:
    data = json.loads(path.read_text())
    commit = str(data.get("commit", ""))
    row = {"file": path.name, "commit": commit[:8], "seed": data.get("seed"), "script": script_of(path, data)}
    if not re.fullmatch(r"[0-9a-f]{40}", commit):
        return {**row, "state": "no clean commit", "changed": []}
    try:
        git("cat-file", "-e", f"{commit}^{{commit}}")
    except subprocess.CalledProcessError:
        return {**row, "state": "commit not in this history", "changed": []}
    changed = code_changes(commit, SHARED + [row["script"]])
    # the script alone: its figures may stand (a change of presentation) but only a rerun says so
    state = "current" if not changed else ("stale (script)" if changed == [row["script"]] else "stale (code)")
    return {**row, "state": state, "changed": changed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=RESULTS, help="results folder (default benchmarks/results)")
    ap.add_argument("--stale", action="store_true", help="exit 1 when any results file is not current")
    ap.add_argument("--json", action="store_true", help="print JSON rather than Markdown")
    args = ap.parse_args(argv)
    files = sorted(args.results.glob("*.json"))
    if not files:
        ap.error(f"no results files in {args.results}")
    try:
        git("rev-parse", "HEAD")
    except (OSError, subprocess.CalledProcessError):
        ap.error(f"{ROOT} is not a git checkout with history (or git is missing): the commits cannot be compared")
    rows = [status(p) for p in files]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        head = git("rev-parse", "--short=8", "HEAD").strip()
        print(f"Results against HEAD {head} (code: {', '.join(SHARED)} and each benchmark's script)\n")
        print("| results | commit | seed | state | code changed since |")
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            ch = ", ".join(r["changed"][:4]) + (f" (+{len(r['changed']) - 4} more)" if len(r["changed"]) > 4 else "")
            print(f"| {r['file']} | {r['commit']} | {r['seed']} | {r['state']} | {ch or '-'} |")
    return 1 if args.stale and any(r["state"] != "current" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
