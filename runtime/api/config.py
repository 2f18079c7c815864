"""Limits of the HTTP API (the ``[serve]`` config table)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ApiConfig:
    max_request_bytes: int = 20 * 1024 * 1024
    max_image_side: int = 4096
    max_candidates: int = 20000
    max_k: int = 50
    check_ik: bool = True
