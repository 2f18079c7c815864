"""Which published benchmark results still describe the code: each results file against the commit it names.

Every ``benchmarks/results/*.json`` records the commit it ran from. A figure is *current* while nothing the
benchmark runs has changed since: the project files its run loaded, where the results file records
them (``loaded_code``, see :func:`code_of`), else the benchmark's own script and every project file it can
reach (:func:`reachable`: the modules of ``abc_memory``, ``runtime``, ``flows``, ``robo_abc`` and
``benchmarks/support`` it imports, at any depth, anywhere in a function body too; those named in strings, as
``"module:Class"`` registries and ``python -m`` / ``-c`` subprocesses do; the data files beside them). So a
change to the grasp executor leaves the retrieval figures current; ``--whole`` counts every package file.
Edits that leave a Python file's syntax tree unchanged once docstrings are dropped (comments, docstrings,
formatting), and edits to a SQL file's ``--`` comments, do not count; any other change does, even one meant
to keep behaviour (a refactor behind a switch that is off), since only a rerun shows that it did.

    python tools/bench_status.py            # a Markdown table, one row per results file
    python tools/bench_status.py --stale    # ... and exit 1 when any file is stale
    python tools/bench_status.py --rerun    # run the stale files' recorded commands again (tools/bench_run.py)
    python tools/bench_status.py --rerun --jobs 2   # ... two at a time; the timing benchmarks after, alone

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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
#: the project's code a benchmark may run besides its own script (``--whole``: all of it counts)
SHARED = ["abc_memory", "runtime", "flows", "robo_abc", "benchmarks/support"]
#: top-level import names -> their folder (``support`` and the scripts: benchmarks put ``benchmarks`` on sys.path)
#: benchmarks whose headline is a time (latency, throughput, speed-up): ``--jobs`` runs them last, one at a time
TIMING = {"api_load", "dift_cache", "flows", "long_recording", "retrieval", "store"}
#: benchmarks that share another's scratch folder or clip cache: ``--jobs`` never runs two of a group at once
SCRATCH = {"object_support": "extraction", "selection": "affordance"}
PACKAGES = {"abc_memory": "abc_memory", "runtime": "runtime", "flows": "flows", "robo_abc": "robo_abc",
            "support": "benchmarks/support"}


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


def _module_file(name: str, root: Path = ROOT) -> Path | None:
    """The file of dotted module ``name`` in the project (a package's ``__init__.py``), or None."""
    parts = name.split(".")
    if parts[0] in PACKAGES:
        base = root / PACKAGES[parts[0]]
    elif len(parts) == 1 and (root / "benchmarks" / f"{parts[0]}.py").is_file():
        return root / "benchmarks" / f"{parts[0]}.py"  # a benchmark importing another one
    else:
        return None
    target = base.joinpath(*parts[1:])
    for cand in (target.with_suffix(".py"), target / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _names_in(tree: ast.AST, package: str) -> set[str]:
    """Module names ``tree`` may load: its imports (relative ones resolved against ``package``) and project
    module names in its strings (registries, ``-m`` targets, code passed to ``python -c``)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)  # ``from pkg import module``
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            text = node.value
            if "import " in text and "\n" in text.strip():
                try:
                    names |= _names_in(ast.parse(text), "")
                except SyntaxError:
                    pass
            head = text.split(":", 1)[0].strip()  # "module:Class" registries
            words = [f"{head}.__main__"] if re.fullmatch(r"[A-Za-z_]\w*", head) else []  # ``-m robo_abc``
            words += re.findall(r"\b[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+", text)  # dotted names anywhere
            names.update(w for w in words if w.split(".")[0] in PACKAGES)
    return names


def reachable(script: str, root: Path = ROOT) -> set[str]:
    """Repo-relative project files that ``script`` can run: modules it imports at any depth (with their
    packages' ``__init__.py``), and the data files in their folders."""
    seen: set[Path] = set()
    todo = [root / script]
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[0] == "benchmarks":  # benchmarks/support/x.py is module support.x
            parts = parts[1:]
        package = ".".join(parts[:-1])  # what a relative import in this file is relative to
        try:
            tree = ast.parse(path.read_text())
        except SyntaxError:
            continue
        for name in _names_in(tree, package):
            bits = name.split(".")
            for k in range(1, len(bits) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__ first
                f = _module_file(".".join(bits[:k]), root)
                if f is not None:
                    todo.append(f)
    files = {p.relative_to(root).as_posix() for p in seen}
    for p in list(seen):  # what a module reads beside it (SQL views, JSON schemas, the browser's page)
        if not (p.parent / "__init__.py").is_file():
            continue  # a benchmark script's folder: its data is its own (results, work)
        for data in p.parent.rglob("*"):
            if data.is_file() and data.suffix not in (".py", ".pyc") and _data_of(data, p.parent):
                files.add(data.relative_to(root).as_posix())
    return files


def _data_of(data: Path, folder: Path) -> bool:
    """Whether ``data`` belongs to ``folder``'s modules: no package folder between them."""
    for parent in data.parents:
        if parent == folder:
            return "__pycache__" not in data.parts
        if (parent / "__init__.py").is_file():
            return False
    return False


def code_of(script: str, data: dict, root: Path = ROOT) -> set[str]:
    """The files whose change makes a results file stale: those its run loaded (``loaded_code``, recorded
    by ``write_results``) with the data files beside them, else (an older file, or a script that runs
    project code in subprocesses, whose imports the file does not record) all that ``script`` reaches."""
    loaded = data.get("loaded_code")
    source = (root / script).read_text() if (root / script).is_file() else ""
    if not isinstance(loaded, list) or "subprocess" in source:
        return reachable(script, root) | {script}
    files = {str(f) for f in loaded} | {script}
    for name in list(files):
        folder = (root / name).parent
        if (folder / "__init__.py").is_file():
            files |= {d.relative_to(root).as_posix() for d in folder.rglob("*")
                      if d.is_file() and d.suffix not in (".py", ".pyc") and _data_of(d, folder)}
    return files


def status(path: Path, whole: bool = False) -> dict:
    data = json.loads(path.read_text())
    commit = str(data.get("commit", ""))
    row = {"file": path.name, "commit": commit[:8], "seed": data.get("seed"), "script": script_of(path, data)}
    if not re.fullmatch(r"[0-9a-f]{40}", commit):
        return {**row, "state": "no clean commit", "changed": []}
    try:
        git("cat-file", "-e", f"{commit}^{{commit}}")
    except subprocess.CalledProcessError:
        return {**row, "state": "commit not in this history", "changed": []}
    paths = SHARED + [row["script"]] if whole else sorted(code_of(row["script"], data))
    changed = code_changes(commit, paths)
    # the script alone: its figures may stand (a change of presentation) but only a rerun says so
    state = "current" if not changed else ("stale (script)" if changed == [row["script"]] else "stale (code)")
    return {**row, "state": state, "changed": changed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=RESULTS, help="results folder (default benchmarks/results)")
    ap.add_argument("--stale", action="store_true", help="exit 1 when any results file is not current")
    ap.add_argument("--json", action="store_true", help="print JSON rather than Markdown")
    ap.add_argument("--rerun", action="store_true",
                    help="run again, one after another, the command each stale file records (written through "
                         "tools/bench_run.py, as make bench does); files without one are listed")
    ap.add_argument("--jobs", type=int, default=1,
                    help="--rerun: run this many at a time (never two sharing a scratch folder), the timing "
                         "benchmarks after them one by one; each into a log under benchmarks/work/rerun-logs")
    ap.add_argument("--python", default=sys.executable, help="the interpreter --rerun runs them with")
    ap.add_argument("--whole", action="store_true",
                    help="count a change to any package file, not only to those the benchmark reaches")
    args = ap.parse_args(argv)
    files = sorted(args.results.glob("*.json"))
    if not files:
        ap.error(f"no results files in {args.results}")
    try:
        git("rev-parse", "HEAD")
    except (OSError, subprocess.CalledProcessError):
        ap.error(f"{ROOT} is not a git checkout with history (or git is missing): the commits cannot be compared")
    rows = [status(p, args.whole) for p in files]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        head = git("rev-parse", "--short=8", "HEAD").strip()
        scope = (f"{', '.join(SHARED)} and each benchmark's script" if args.whole
                 else "each benchmark's script and the project files it reaches")
        print(f"Results against HEAD {head} (code: {scope})\n")
        print("| results | commit | seed | state | code changed since |")
        print("| --- | --- | --- | --- | --- |")
        for r in rows:
            ch = ", ".join(r["changed"][:4]) + (f" (+{len(r['changed']) - 4} more)" if len(r["changed"]) > 4 else "")
            print(f"| {r['file']} | {r['commit']} | {r['seed']} | {r['state']} | {ch or '-'} |")
    if args.rerun:
        return rerun([r for r in rows if r["state"] != "current"], args.results, args.python, args.jobs)
    return 1 if args.stale and any(r["state"] != "current" for r in rows) else 0


def _commands(stale: list[dict], results: Path) -> list[list[str]]:
    """The distinct recorded commands of the stale files (a command that wrote several files appears once)."""
    commands: list[list[str]] = []
    for r in stale:
        command = json.loads((results / r["file"]).read_text()).get("command")
        if not (isinstance(command, list) and command and all(isinstance(c, str) for c in command)):
            print(f"# {r['file']}: no recorded command (written before tools/bench_run.py); "
                  "see the Makefile's bench target", file=sys.stderr)
            continue
        if command not in commands:
            commands.append(command)
    return commands


def _script(command: list[str]) -> str:
    return Path(command[0]).stem


def rerun(stale: list[dict], results: Path, python: str, jobs: int = 1, logs: Path | None = None) -> int:
    """Run the recorded command of each stale file once (a command that writes several files runs once).

    ``jobs`` > 1 runs that many at a time, each into its own log under ``logs``, never two that share a
    scratch folder (:data:`SCRATCH`), then the timing benchmarks (:data:`TIMING`) one by one on a quiet
    machine: a latency measured beside another benchmark would not be the machine's."""
    commands = _commands(stale, results)
    if jobs <= 1:
        for command in commands:
            line = [python, str(ROOT / "tools" / "bench_run.py"), *command]
            print("+ " + " ".join(line[1:]), flush=True)
            done = subprocess.run(line, cwd=ROOT)
            if done.returncode != 0:
                print(f"{' '.join(command)} failed (exit {done.returncode})", file=sys.stderr)
                return done.returncode
        return 0
    logs = logs or ROOT / "benchmarks" / "work" / "rerun-logs"
    logs.mkdir(parents=True, exist_ok=True)
    quality = [c for c in commands if _script(c) not in TIMING]
    timing = [c for c in commands if _script(c) in TIMING]
    rc = _run_parallel(quality, python, jobs, logs)
    return rc if rc else _run_parallel(timing, python, 1, logs)


def _run_parallel(commands: list[list[str]], python: str, jobs: int, logs: Path) -> int:
    """Run ``commands`` ``jobs`` at a time (one per scratch group); after a failure start no more."""
    pending, running, failed = list(commands), {}, 0
    while running or (pending and not failed):
        busy = {SCRATCH.get(_script(c), _script(c)) for c, _ in running.values()}
        for command in [] if failed else list(pending):
            group = SCRATCH.get(_script(command), _script(command))
            if len(running) >= jobs or group in busy:
                continue
            log = logs / ("-".join([_script(command), *(a.lstrip("-") for a in command[1:])])[:120] + ".log")
            line = [python, str(ROOT / "tools" / "bench_run.py"), *command]
            print(f"+ {' '.join(line[1:])}  (log: {log})", flush=True)
            handle = log.open("w")
            running[subprocess.Popen(line, cwd=ROOT, stdout=handle, stderr=subprocess.STDOUT)] = (command, handle)
            busy.add(group)
            pending.remove(command)
        for proc in [p for p in running if p.poll() is not None]:
            command, handle = running.pop(proc)
            handle.close()
            if proc.returncode != 0:
                print(f"{' '.join(command)} failed (exit {proc.returncode}); see its log", file=sys.stderr)
                failed = failed or proc.returncode
        if running:
            time.sleep(0.2)
    return failed


if __name__ == "__main__":
    sys.exit(main())
