"""Shared helpers for the benchmark scripts (not a benchmark): percentiles, machine description, JSON + Markdown output."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parents[1] / "results"
WORK = Path(__file__).resolve().parents[1] / "work"


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def commit() -> str:
    """The git commit the benchmark ran from (``-dirty`` when the tree had uncommitted changes)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
        # results files written by this or another benchmark do not change the code that made them
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)benchmarks/results"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def provenance(seed, seeds: str | None = None) -> dict:
    """What every results file records: the commit it ran from and its seed (``seeds`` says how the
    script draws when one number does not)."""
    out = {"commit": commit(), "seed": seed}
    if seeds:
        out["seeds"] = seeds
    return out


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float] | None:
    """Wilson score interval of a rate of ``k`` successes in ``n`` trials (95 % for z = 1.96); None if n = 0.

    Headline rates here come from 20-100 trials: a reader needs the interval to tell a gap to a goal, or
    between two rows, from the noise of the sample."""
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, float(centre - half)), min(1.0, float(centre + half))


def ci_text(rate: float | None, n: int | None, digits: int = 2) -> str:
    """``[lo, hi]`` of a rate measured on ``n`` trials (the count is the rate times n, rounded), or ``-``."""
    if rate is None or not n:
        return "-"
    lo, hi = wilson(int(round(rate * n)), int(n))
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q)) if len(values) else float("nan")


def write_results(name: str, payload, markdown: str) -> Path:
    if isinstance(payload, dict) and "commit" not in payload:
        payload = {**provenance(payload.get("seed")), **payload}
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(payload, indent=2, default=str) + "\n")
    (RESULTS / f"{name}.md").write_text(markdown.rstrip() + "\n")
    return path


def generator_key() -> str:
    """A short hash of the synthetic generator's source (``abc_memory/synth/*.py``): rendered clips are
    cached per key, so a change to the generator renders them again."""
    import hashlib

    h = hashlib.sha256()
    for p in sorted((Path(__file__).resolve().parents[2] / "abc_memory" / "synth").glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:10]


def cached_clips(name: str, categories, per_category: int, seed: int) -> Path:
    """``per_category`` synthetic clips of each of ``categories`` at ``seed``, rendered once into
    ``work/clips/<name>-seed<S>-n<N>-g<generator key>`` and reused by later runs (rendering is most of a
    benchmark's set-up time). The folder appears whole or not at all: it is rendered beside and renamed."""
    import shutil

    from abc_memory.synth.clips import generate_clips

    out = WORK / "clips" / f"{name}-seed{seed}-n{per_category}-g{generator_key()}"
    index = out / "index.json"
    if index.exists() and set(json.loads(index.read_text()).get("categories", [])) == set(categories):
        return out
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    generate_clips(tmp, list(categories), per_category, seed)
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out
