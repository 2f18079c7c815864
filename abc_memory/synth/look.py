"""A clip's look: the person's skin, the scene's light, and which things in it are skin-like.

Drawn per clip from its own seed stream (``LOOK_STREAM``), before anything else is painted, so the
same seed gives the same look. A share of clips (``skin_like_share``) is *skin-like*: one or more of
its parts (``skin_like_parts``: the table, the target object's held part, the sleeve, a distractor)
take colours near the clip's own skin tone (:mod:`abc_memory.synth.materials`); in every other clip
nothing but the hand is skin-like under the generator's skin model (:mod:`abc_memory.synth.skin_optics`).
The clip's ``gt.json`` records all of it under ``look``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from abc_memory.synth import materials as MT
from abc_memory.synth import skin_optics as SO

LOOK_STREAM = 13  # seed stream of a clip's look (its plan uses the clip seed itself)
SKIN_LIKE_PARTS = ("table", "object", "sleeve", "distractor")
# categories whose held part has no material that can look like skin (a wine glass's stem is glass)
NO_SKIN_LIKE_OBJECT = ("wine_glass",)


@dataclass(frozen=True)
class LookConfig:
    """The person, the light and the skin-like share of the synthetic clips."""

    skin: SO.SkinOpticsConfig = field(default_factory=SO.SkinOpticsConfig)
    illuminant: SO.IlluminantConfig = field(default_factory=SO.IlluminantConfig)
    materials: MT.MaterialConfig = field(default_factory=MT.MaterialConfig)
    # share of clips with skin-coloured things in them (real kitchens: wooden counters and handles,
    # cardboard, bread, beige plastic, sleeves); the rest hold nothing skin-like but the hand
    skin_like_share: float = 0.3
    # what may be skin-like in such a clip, and how often each is picked (weights, same order)
    skin_like_parts: tuple[str, ...] = SKIN_LIKE_PARTS
    skin_like_part_weights: tuple[float, ...] = (0.35, 0.3, 0.2, 0.15)
    # a skin-like clip has 1 to this many skin-like parts
    skin_like_max_parts: int = 2
    # materials of a skin-like table (wood counters, cork boards, cardboard)
    skin_like_table_materials: tuple[str, ...] = ("wood", "wood", "cork", "cardboard")
    # materials of sleeves
    sleeve_materials: tuple[str, ...] = ("fabric",)

    def __post_init__(self) -> None:
        if not 0.0 <= self.skin_like_share <= 1.0:
            raise ValueError(f"look.skin_like_share must be in [0, 1], got {self.skin_like_share}")
        bad = [p for p in self.skin_like_parts if p not in SKIN_LIKE_PARTS]
        if bad or len(self.skin_like_parts) != len(self.skin_like_part_weights) or not self.skin_like_parts:
            raise ValueError(f"look.skin_like_parts must be some of {SKIN_LIKE_PARTS}, one weight each; "
                             f"got {self.skin_like_parts} / {self.skin_like_part_weights}")


@dataclass(frozen=True)
class Look:
    skin: SO.SkinTone
    illuminant: SO.Illuminant
    skin_like: bool
    skin_like_parts: tuple[str, ...]
    seed: int

    @property
    def tone(self) -> tuple[float, float, float]:
        """The skin's linear sRGB under D65 (what skin-like colours are matched to)."""
        return self.skin.linear_rgb

    def paint_rng(self, what: str) -> np.random.Generator:
        """A seeded generator for painting ``what`` (table, sleeve, ...), independent of the rest."""
        return np.random.default_rng([self.seed, LOOK_STREAM, zlib.crc32(what.encode())])


def sample_look(seed: int, category: str, config: LookConfig = LookConfig()) -> Look:
    rng = np.random.default_rng([int(seed), LOOK_STREAM])
    tone = SO.sample_skin(rng, config.skin)
    light = SO.sample_illuminant(rng, config.illuminant)
    skin_like = bool(rng.uniform() < config.skin_like_share)
    parts: tuple[str, ...] = ()
    if skin_like:
        names = [p for p in config.skin_like_parts if not (p == "object" and category in NO_SKIN_LIKE_OBJECT)]
        w = np.array([config.skin_like_part_weights[config.skin_like_parts.index(p)] for p in names], float)
        k = int(rng.integers(1, min(config.skin_like_max_parts, len(names)) + 1))
        pick = rng.choice(len(names), size=k, replace=False, p=w / w.sum())
        parts = tuple(sorted(names[i] for i in pick))
    return Look(tone, light, skin_like, parts, int(seed))


def object_skin_slots(category: str, stationary: bool) -> tuple[str, ...]:
    """The colour slots of the target that a skin-like ``object`` part paints: the held part (and its
    label or band); for drawers and doors, the wooden front / door behind the handle."""
    return ("support", "front") if stationary else ("held*",)
