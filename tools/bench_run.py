"""Run one benchmark script and record in each results file it writes the project code its run loaded.

    python tools/bench_run.py benchmarks/extraction.py --seed 1 ...

The script runs as ``__main__`` with its own arguments, as ``python benchmarks/<script>.py`` would run it
(its folder first on ``sys.path``). When it ends, each results file it wrote (``benchmarks/results/*.json``,
through ``Path.write_text`` as every script writes them) gets ``loaded_code``, the repo-relative Python
files of this project the run imported (the script included), and ``command``, the script and its
arguments. ``tools/bench_status.py`` then counts a results file stale only when one of those files (or a
data file beside one) changed, so a change to code the run never loaded leaves its figures current, and
``--rerun`` runs the stale files' commands again. A wrapper rather than a change to the benchmark helpers,
which every results file depends on: the helpers stay as the published figures ran them.
"""

from __future__ import annotations

import json
import pathlib
import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def loaded_code(root: Path = ROOT) -> list[str]:
    """Repo-relative Python files of this project among the modules this process has imported."""
    out = set()
    for module in list(sys.modules.values()):  # the script itself is module __main__
        f = getattr(module, "__file__", None)
        if not f:
            continue
        try:
            rel = Path(f).resolve().relative_to(root)
        except ValueError:
            continue
        if rel.suffix == ".py" and rel.parts[0] not in (".venv", "tests", "tools") and "work" not in rel.parts:
            out.add(rel.as_posix())
    return sorted(out)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        if not argv:
            print("usage: python tools/bench_run.py benchmarks/<script>.py [its arguments...]", file=sys.stderr)
            return 2
        print(__doc__.strip())
        return 0
    script = Path(argv[0]).resolve()
    if not script.is_file() or script.parent != ROOT / "benchmarks":
        print(f"bench_run: {argv[0]} is not a script in {ROOT / 'benchmarks'}", file=sys.stderr)
        return 2
    sys.path[0] = str(script.parent)  # as ``python benchmarks/<script>.py`` has it (not tools/)
    sys.argv = [str(script), *argv[1:]]
    results = (ROOT / "benchmarks" / "results").resolve()
    written: set[Path] = set()
    write_text = pathlib.Path.write_text

    def recording_write_text(self, *args, **kwargs):
        out = write_text(self, *args, **kwargs)
        if self.suffix == ".json" and self.resolve().parent == results:
            written.add(self.resolve())
        return out

    pathlib.Path.write_text = recording_write_text  # this process's writes only: runs side by side are safe
    code = 0
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        pathlib.Path.write_text = write_text
    if code == 0:
        command = [script.relative_to(ROOT).as_posix(), *argv[1:]]
        record(sorted(written), sorted(set(loaded_code()) | {command[0]}), command)
    return code


def record(paths: list[Path], files: list[str], command: list[str] | None = None) -> list[Path]:
    """Add ``loaded_code`` (``files``) and the ``command`` that wrote it (script and arguments, what
    ``bench_status.py --rerun`` runs again) to each results file of ``paths``."""
    done = []
    for path in paths:
        data = json.loads(path.read_text())
        if isinstance(data, dict):
            data["loaded_code"] = files
            if command is not None:
                data["command"] = command
            path.write_text(json.dumps(data, indent=2, default=str) + "\n")
            done.append(path)
    return done


if __name__ == "__main__":
    sys.exit(main())
