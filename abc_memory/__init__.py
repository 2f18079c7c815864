"""Robo-ABC affordance memory: egocentric video in, affordance memory records out.

The memory-building half of the system (frame sources, detections, contact
extraction, encoders) and the memory store itself (versioned Parquet shards,
DuckDB views, retrieval) live here; the robot side lives in ``runtime``.
"""

__version__ = "0.2.0"

# Bumped whenever the memory a build produces for the same inputs changes.
PIPELINE_VERSION = "abc-pipeline-2"  # 2: per-event random draws seeded by what the event sees
