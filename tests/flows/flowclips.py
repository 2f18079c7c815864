"""Short synthetic clips for the flow tests, rendered once and kept in pytest's cache.

Rendering is the slow part of these tests (a few seconds a clip); the generator
is deterministic, so the clips are cached under a key made of the generator's
source code and its arguments: a change to either renders them again. The
cache is filled through a temporary folder and a rename, so concurrent test
sessions never see half-written clips.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

# Short clips that still give memories with the exact (JSONL) detections: 21 frames of 456x256.
CLIP_KW = {"width": 456, "height": 256, "duration_s": 0.7, "texture_px": 256}
SEED = 0
STALE_AFTER_S = 3600  # clips of an older generator, unused for this long, are deleted


def _key(categories: tuple[str, ...], per_category: int) -> str:
    import abc_memory.synth as synth

    h = hashlib.sha256(repr((categories, per_category, SEED, sorted(CLIP_KW.items()))).encode())
    for p in sorted(Path(synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def synthetic_clips(cache_root: Path, categories: tuple[str, ...], per_category: int) -> dict[str, list[Path]]:
    """``{category: [clip folder, ...]}``, rendered into ``cache_root`` unless already there."""
    from abc_memory.synth.clips import ClipConfig, generate_clips

    target = Path(cache_root) / f"clips-{_key(categories, per_category)}"
    if not (target / "DONE").exists():
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-clips-", dir=cache_root))
        generate_clips(tmp, list(categories), per_category=per_category, seed=SEED, formats=("mp4",),
                       config=ClipConfig(**CLIP_KW))
        (tmp / "DONE").write_text("ok\n")
        try:
            os.rename(tmp, target)
        except OSError:  # another session got there first
            shutil.rmtree(tmp, ignore_errors=True)
        for old in Path(cache_root).glob("clips-*"):
            if old != target and time.time() - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
    return {c: sorted(p for p in (target / c).iterdir() if p.is_dir()) for c in categories}
