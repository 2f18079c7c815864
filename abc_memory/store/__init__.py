"""The affordance-memory warehouse: Parquet shards, DuckDB views, retrieval."""

from abc_memory.store.hits import Hit
from abc_memory.store.store import AppendResult, MemoryStore, StoreConfig, StoreInfo

__all__ = ["AppendResult", "Hit", "MemoryStore", "StoreConfig", "StoreInfo"]
