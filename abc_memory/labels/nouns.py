"""EPIC-KITCHENS noun keys -> memory category names, and the categories kept by default.

EPIC-KITCHENS-100 names objects by noun *keys* (``EPIC_100_noun_classes.csv``):
a head noun, then its modifiers after colons, most specific last
(``board:chopping``, ``peeler:potato``, ``machine:washing``). A memory category
must be a folder-safe name (letters, digits, ``_``, ``-``), so the rule is:

    reverse the colon-separated parts, join them with ``_``, lower-case,
    anything but letters and digits becomes ``_``

``board:chopping`` -> ``chopping_board``, ``top:cooker`` -> ``cooker_top``,
``glass:wine`` -> ``wine_glass``, ``knife`` -> ``knife``. The rule is a function
of the key only (no table to keep up to date), reversible for keys of one
modifier, and gives English word order for EPIC's keys.

The default kept list is the paper's nine seen categories (the categories the
project's memory and benchmarks use); ``--nouns all`` keeps every noun.
"""

from __future__ import annotations

import re

from abc_memory.errors import UserError

#: the paper's seen categories (AGD20K-style names): the default ``--nouns``
PAPER_CATEGORIES = ("bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors", "wine_glass")
RULE_VERSION = "epic-noun-rule-1"
_NOT_NAME = re.compile(r"[^a-z0-9]+")


def category_of_noun(key: str) -> str:
    """The category name of an EPIC noun key (see the module docstring for the rule)."""
    parts = [p.strip() for p in str(key).strip().lower().split(":") if p.strip()]
    name = "_".join(_NOT_NAME.sub("_", p).strip("_") for p in reversed(parts))
    name = re.sub(r"_+", "_", name).strip("_")
    if not name:
        raise ValueError(f"noun {key!r} has no letters or digits")
    return name


def parse_nouns(text: str | None) -> frozenset[str] | None:
    """``--nouns`` as a set of category names (keys are mapped by the rule); ``None`` keeps every noun.

    ``None`` or empty: the paper's categories; ``all``: every noun."""
    if text is None or not str(text).strip():
        return frozenset(PAPER_CATEGORIES)
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if items == ["all"]:
        return None
    out = set()
    for item in items:
        try:
            out.add(category_of_noun(item))
        except ValueError as exc:
            raise UserError(f"--nouns: {exc}") from exc
    return frozenset(out)
