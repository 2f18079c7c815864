"""Short synthetic clips for the flow tests, rendered once and kept in pytest's cache (``cache.py``)."""

from __future__ import annotations

from pathlib import Path

from tests.support.cache import cached_folder, synth_key

# Short clips that still give memories with the exact (JSONL) detections: 21 frames of 456x256.
CLIP_KW = {"width": 456, "height": 256, "duration_s": 0.7, "texture_px": 256}
SEED = 0


def synthetic_clips(cache_root: Path, categories: tuple[str, ...], per_category: int) -> dict[str, list[Path]]:
    """``{category: [clip folder, ...]}``, rendered into ``cache_root`` unless already there."""
    from abc_memory.synth.clips import ClipConfig, generate_clips

    def make(folder: Path) -> None:
        generate_clips(folder, list(categories), per_category=per_category, seed=SEED, formats=("mp4",),
                       config=ClipConfig(**CLIP_KW))

    key = synth_key(categories, per_category, SEED, sorted(CLIP_KW.items()))
    target = cached_folder(cache_root, "clips", key, make)
    return {c: sorted(p for p in (target / c).iterdir() if p.is_dir()) for c in categories}
