"""Scheduled memory building: serve the build flow as a deployment that watches an inbox.

``serve_inbox`` registers ``robo-abc-build-memory/<name>`` on the Prefect API
(``PREFECT_API_URL``, e.g. a local ``prefect server start``) with a cron or
interval schedule, and runs each scheduled flow run in a subprocess of this
process until it is stopped. Every run looks at the whole inbox, and the
per-video cache makes that cheap: only new or changed videos do work.

``limit`` (default 1) keeps runs from overlapping when one takes longer than the
interval; ``settle_seconds`` leaves a video that is still being copied for the
next run.
"""

from __future__ import annotations

import os
from pathlib import Path

from abc_memory.errors import UserError

DEFAULT_NAME = "robo-abc-inbox"


def schedule_kwargs(cron: str | None, interval: float | None) -> dict:
    """``cron=`` or ``interval=`` for ``Flow.serve``, validated (exactly one; a cron Prefect accepts)."""
    if (cron is None) == (interval is None):
        raise UserError("give exactly one of --cron EXPR or --interval SECONDS")
    if cron is not None:
        from prefect.client.schemas.schedules import CronSchedule

        try:
            CronSchedule(cron=cron)
        except Exception as exc:  # noqa: BLE001 - pydantic's ValidationError or ValueError
            raise UserError(f"invalid cron expression {cron!r}: {str(exc).splitlines()[-1]}") from None
        return {"cron": cron}
    if not interval or interval <= 0:
        raise UserError(f"--interval must be a positive number of seconds, got {interval}")
    return {"interval": float(interval)}


def deployment_parameters(inbox: str | Path, store: str | Path, **options) -> dict:
    """The flow parameters the deployment runs with (absolute paths: runs start in another process)."""
    from abc_memory.store.location import resolve_root

    inbox, store = Path(inbox).resolve(), resolve_root(store)
    if not inbox.is_dir():
        raise UserError(f"inbox {inbox} is not a folder (expected <inbox>/<category>/<video>)")
    import dataclasses

    from abc_memory.config import to_dict

    params = {"inbox": str(inbox), "store": str(store)}
    # a typed config is stored in its JSON form; each run validates it back (flows.build_flow.build_config_from)
    params.update({k: to_dict(v) if dataclasses.is_dataclass(v) else v for k, v in options.items() if v is not None})
    return params


def serve_inbox(inbox: str | Path, store: str | Path, *, cron: str | None = None, interval: float | None = None,
                name: str = DEFAULT_NAME, limit: int = 1, **options) -> None:
    """Serve the build flow on a schedule until interrupted (blocks). ``options``: build flow parameters."""
    from flows.build_flow import build_memory_flow

    sched = schedule_kwargs(cron, interval)
    params = deployment_parameters(inbox, store, **options)
    if not os.environ.get("PREFECT_API_URL"):
        from prefect.settings import PREFECT_API_URL

        if not PREFECT_API_URL.value():
            print("robo-abc: warning: PREFECT_API_URL is not set; runs go to a temporary API and are not "
                  "kept. Start `prefect server start` and set PREFECT_API_URL=http://127.0.0.1:4200/api")
    build_memory_flow.serve(
        name=name,
        parameters=params,
        limit=limit,
        description=f"Build affordance memory from {params['inbox']} into {params['store']}",
        tags=["robo-abc"],
        **sched,
    )
