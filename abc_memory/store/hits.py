"""What a retrieval returns (a light module: the store and the retrieval index both name it)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime


@dataclass
class Hit:
    """One retrieved memory: its id, cosine similarity and record (without crop and embedding)."""

    id: str
    score: float
    category: str
    record: dict

    def to_json(self) -> dict:
        rec = {k: (v.isoformat() if isinstance(v, datetime) else v) for k, v in self.record.items()}
        return {"id": self.id, "score": self.score, "category": self.category, "record": rec}
