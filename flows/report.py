"""Run reports: what one build did, per video and per category, as Markdown and as table rows.

A report is made from the per-video summaries the build tasks return (cached
tasks return the summary of the run that really built them, with their status
set to ``cached``). The same content goes to three places: a Markdown file
beside the store (``<store>/reports/run-<timestamp>-<run>.md``, readable
without Prefect), a Prefect Markdown artifact and a Prefect table artifact
(visible in the UI under the flow run). Rendering is pure so it is tested
without a Prefect API.
"""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

# Status of one video in one run.
BUILT = "built"  # processed in this run
CACHED = "cached"  # Prefect cache hit: unchanged video, same config and code version
IN_STORE = "in-store"  # cache miss, but the store already held this exact build (e.g. after a kill)
FAILED = "failed"  # the task failed after its retries (I/O trouble or a bug); nothing of it was stored
STATUSES = (BUILT, CACHED, IN_STORE, FAILED)

REPORTS_DIR = "reports"
ARTIFACT_KEY = "robo-abc-build-report"
TABLE_ARTIFACT_KEY = "robo-abc-build-videos"


def video_row(s: dict) -> dict:
    """One flat row per video, the columns of the table artifact."""
    reasons = s.get("reject_reasons") or {}
    return {
        "category": s.get("category", ""),
        "video": s.get("source_uri", ""),
        "status": s.get("status", ""),
        "events": int(s.get("events", 0)),
        "accepted": int(s.get("records", 0)),
        "added": int(s.get("added", 0)) if s.get("status") == BUILT else 0,
        "rejected": int(s.get("rejected", 0)),
        "reject_reasons": ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())),
        "frames": int(s.get("frames", 0)),
        "decoded": int(s.get("frames_decoded", 0)),
        "resumed_from": int(s.get("resumed_from", 0)),
        "labels": ", ".join(f"{k}: {v}" for k, v in (s.get("records_by_category") or {}).items())
        if s.get("category") == "(annotations)" else "",
        "error": s.get("error") or "",
    }


def category_totals(summaries: list[dict]) -> list[dict]:
    """Per category: videos by status, events, accepted, new records and rejects by reason."""
    out: dict[str, dict] = {}
    for s in summaries:
        cat = s.get("category", "")
        t = out.setdefault(
            cat,
            {"category": cat, "videos": 0, **{k: 0 for k in STATUSES}, "events": 0, "accepted": 0, "added": 0,
             "rejected": 0, "reasons": Counter()},
        )
        t["videos"] += 1
        t[s.get("status", FAILED)] = t.get(s.get("status", FAILED), 0) + 1
        t["events"] += int(s.get("events", 0))
        t["accepted"] += int(s.get("records", 0))
        if s.get("status") == BUILT:
            t["added"] += int(s.get("added", 0))
        t["rejected"] += int(s.get("rejected", 0))
        t["reasons"].update(s.get("reject_reasons") or {})
    rows = []
    for cat in sorted(out):
        t = out[cat]
        t["reject_reasons"] = ", ".join(f"{k}: {v}" for k, v in sorted(t.pop("reasons").items()))
        rows.append(t)
    return rows


def _md_table(rows: list[dict], columns: list[str]) -> str:
    def cell(v) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def render_markdown(summaries: list[dict], *, meta: dict) -> str:
    """The whole report as Markdown: a header with the run's settings, categories, then videos."""
    cats = category_totals(summaries)
    counts = Counter(s.get("status") for s in summaries)
    head = [f"# Robo-ABC memory build: {meta.get('flow', 'build')}", ""]
    for key in ("started", "finished", "flow_run", "store", "inbox", "runner", "detector", "encoder_id",
                "config_hash", "pipeline_version"):
        if meta.get(key) not in (None, ""):
            head.append(f"- **{key}**: `{meta[key]}`")
    head.append(
        f"- **videos**: {len(summaries)} ({', '.join(f'{k} {counts.get(k, 0)}' for k in STATUSES)}); "
        f"new records {sum(c['added'] for c in cats)}"
    )
    parts = ["\n".join(head), "## Categories",
             _md_table(cats, ["category", "videos", *STATUSES, "events", "accepted", "added", "rejected",
                              "reject_reasons"]),
             "## Videos",
             _md_table([video_row(s) for s in sorted(summaries, key=lambda s: (s.get("category", ""),
                                                                                s.get("source_uri", "")))],
                       ["category", "video", "status", "frames", "decoded", "events", "accepted", "added",
                        "rejected", "reject_reasons", "labels", "resumed_from", "error"])]
    if not summaries:
        parts.append("_No videos found._")
    return "\n\n".join(parts) + "\n"


def write_report(store_root: str | Path, markdown: str, *, run_id: str = "", now: datetime | None = None) -> Path:
    """Write the report beside the store, under a name that sorts by time; never overwrites another."""
    from abc_memory.store.location import is_remote, store_location

    now = now or datetime.now(UTC)
    folder = store_location(store_root) / REPORTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"run-{now.strftime('%Y%m%dT%H%M%SZ')}" + (f"-{run_id[:8]}" if run_id else "")
    path = folder / f"{stem}.md"
    n = 1
    while path.exists():
        path = folder / f"{stem}-{n}.md"
        n += 1
    if is_remote(path):
        path.write_text(markdown)  # one PUT: atomic
        return path
    tmp = path.with_name(f".tmp-{path.name}")
    tmp.write_text(markdown)
    tmp.replace(path)
    return path


def publish_artifacts(summaries: list[dict], markdown: str) -> None:
    """The report as Prefect artifacts of the current flow run (shown in the UI's Artifacts tab)."""
    from prefect.artifacts import create_markdown_artifact, create_table_artifact

    create_markdown_artifact(markdown=markdown, key=ARTIFACT_KEY, description="Robo-ABC memory build report")
    rows = [video_row(s) for s in summaries]
    if rows:
        create_table_artifact(table=rows, key=TABLE_ARTIFACT_KEY, description="Per-video results of the build")
