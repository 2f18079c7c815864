"""The one rule for category names: each is a folder of the store (``memory/category=<name>``).

Lower case ASCII letters, digits, ``_`` and ``-``, starting with a letter or digit
(``chopping_board``, ``wine_glass``, ``spatula-2``). Input is trimmed and lower-cased
first (``" Mug "`` is ``mug``); anything else (a space, ``/``, ``=``, a leading dot)
is refused with a message that says this rule, never quietly rewritten.
"""

from __future__ import annotations

import re

from abc_memory.errors import UserError

_NAME = re.compile(r"[a-z0-9][a-z0-9_-]*")


def category_name(name, error: type[UserError] = UserError) -> str:
    """``name`` trimmed and lower-cased, or ``error`` saying why it cannot name a category."""
    cat = str(name).strip().lower()
    if not _NAME.fullmatch(cat):
        raise error(f"invalid category name {name!r}: use lower-case letters, digits, '_' or '-', starting "
                    "with a letter or digit (e.g. chopping_board)")
    return cat
