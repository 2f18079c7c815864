"""A small synthetic long recording for the tests, composed once and kept in pytest's cache (``cache.py``).

Three clips of three seconds (cup, knife, mug: mug is outside the paper's nine
categories, so the default ``--nouns`` rejects its events), grasps every ~7 s
over 30 s, in the EPIC layout (frames, tar, HOA pickle, action CSV) and as MP4.
"""

from __future__ import annotations

from pathlib import Path

from tests.support.cache import cached_folder, synth_key

CATEGORIES = ("cup", "knife", "mug")
SEED = 0
KW = {"minutes": 0.5, "grasp_every_s": 7.0, "clips_per_category": 1}


def recording(cache_root: Path) -> Path:
    """The recording folder (see ``abc_memory.synth.recording`` for its layout)."""
    from abc_memory.synth.clips import ClipConfig
    from abc_memory.synth.recording import RecordingConfig, generate_recording

    def make(folder: Path) -> None:
        generate_recording(folder, CATEGORIES, seed=SEED, formats=("mp4", "frames", "tar"),
                           config=RecordingConfig(**KW, clip=ClipConfig(texture_px=512)))

    return cached_folder(cache_root, "rec", synth_key(CATEGORIES, SEED, sorted(KW.items())), make)
