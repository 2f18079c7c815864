"""Categories of memories: one per source (``--category``, a labels file) or one per contact event
(``--annotations``: EPIC-KITCHENS-100 action CSVs or a plain per-segment file)."""

from abc_memory.labels.annotations import (
    Annotations,
    Decision,
    Segment,
    VideoLabels,
    load_annotations,
    load_noun_classes,
    source_names,
)
from abc_memory.labels.nouns import PAPER_CATEGORIES, category_of_noun, parse_nouns

__all__ = [
    "Annotations",
    "Decision",
    "PAPER_CATEGORIES",
    "Segment",
    "VideoLabels",
    "category_of_noun",
    "load_annotations",
    "load_noun_classes",
    "parse_nouns",
    "source_names",
]
