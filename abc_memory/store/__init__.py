"""The affordance-memory warehouse: Delta Lake tables of Parquet files, DuckDB views, retrieval."""

from abc_memory.store import delta_store  # noqa: F401,E402 - registers format 2.x (Delta Lake) with MemoryStore
from abc_memory.store.hits import Hit
from abc_memory.store.store import AppendResult, MemoryStore, StoreConfig, StoreInfo

__all__ = ["AppendResult", "Hit", "MemoryStore", "StoreConfig", "StoreInfo"]
