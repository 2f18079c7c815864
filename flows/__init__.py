"""Prefect flows over the memory builder: scheduled inbox builds, incremental categories, Dask scale-out.

The flows are thin: one task per video calls ``abc_memory.build``; everything
else (caching by content, atomic commits, reports) is wiring. See
:mod:`flows.build_flow`, :mod:`flows.schedule`, :mod:`flows.report`.
"""

from abc_memory.config import register_stage

register_stage("flows", "flows.build_flow:FlowConfig")  # how the flows run; the method is [build]
