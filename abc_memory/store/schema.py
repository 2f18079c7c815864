"""The memory record: the Arrow schema in code is the one source of truth.

``schemas/memory_record.v1.json`` and ``schemas/detections.v1.json`` are
generated from this module (``python -m abc_memory.store.schema``); a test fails
when they drift apart.

The embedding is a fixed-size float32 list whose size is the store's
``embedding_dim`` (``meta/info.json``); every vector query casts it back to a
fixed-size array (DuckDB reads fixed-size lists as variable lists).
"""

from __future__ import annotations

import hashlib
import json
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyarrow as pa

from abc_memory import PIPELINE_VERSION
from abc_memory.detections.types import CONTACT_STATES, HAND_SIDES

# Format of the store on disk. A reader refuses a newer *major* version.
# 1.1: sources.labels_hash (per-event labels) and the progress table (long videos committed in batches).
FORMAT_VERSION = "1.1"
FORMAT_MAJOR = int(FORMAT_VERSION.split(".")[0])

POINT = pa.list_(pa.float32(), 2)
BOX = pa.list_(pa.float32(), 4)

_FIELDS_DOC = {
    "id": "content hash of the record (sha256 of category, source hash, frames, points and crop), hex",
    "category": "object category label, lower case",
    "crop": "the object crop from the clear frame, encoded image bytes",
    "crop_format": "'png' or 'jpeg'",
    "crop_width": "crop width in pixels",
    "crop_height": "crop height in pixels",
    "crop_box": "crop box [x1, y1, x2, y2] in pixels of the clear source frame",
    "contact_points": "the sampled contact points (x, y) in crop pixels (5 by default)",
    "contact_mean": "mean of the homography-mapped contact points (x, y) in crop pixels",
    "source_uri": "where the clip came from (absolute path or URI)",
    "source_hash": "content hash of the source file(s), sha256 hex",
    "frame_contact": "0-based index of the first contact frame F_j",
    "frame_clear": "0-based index of the clearest unoccluded frame F_c",
    "hand_side": "'left' or 'right'",
    "contact_state": "contact state of the hand at F_j (portable_object or stationary_object)",
    "blur_score": "variance of the Laplacian of F_c inside the object box",
    "homography_inliers": "fewest RANSAC inliers over the chained homographies F_j -> F_c",
    "reprojection_error": "largest mean inlier reprojection error (px) over the chain",
    "detector": "id of the hand-object detector backend",
    "embedding": "L2-normalised image embedding of the crop",
    "encoder_id": "id of the encoder (model and weights) that made the embedding",
    "pipeline_version": "version of the memory-building pipeline",
    "config_hash": "hash of the build configuration",
    "created_at": "when the record was made (UTC)",
}


def memory_schema(embedding_dim: int) -> pa.Schema:
    """The Arrow schema of one memory record for a store of ``embedding_dim``."""
    fields = [
        pa.field("id", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("crop", pa.binary(), nullable=False),
        pa.field("crop_format", pa.string(), nullable=False),
        pa.field("crop_width", pa.int32(), nullable=False),
        pa.field("crop_height", pa.int32(), nullable=False),
        pa.field("crop_box", BOX, nullable=False),
        pa.field("contact_points", pa.list_(POINT), nullable=False),
        pa.field("contact_mean", POINT, nullable=False),
        pa.field("source_uri", pa.string(), nullable=False),
        pa.field("source_hash", pa.string(), nullable=False),
        pa.field("frame_contact", pa.int32(), nullable=False),
        pa.field("frame_clear", pa.int32(), nullable=False),
        pa.field("hand_side", pa.string(), nullable=False),
        pa.field("contact_state", pa.string(), nullable=False),
        pa.field("blur_score", pa.float32(), nullable=False),
        pa.field("homography_inliers", pa.int32(), nullable=False),
        pa.field("reprojection_error", pa.float32(), nullable=False),
        pa.field("detector", pa.string(), nullable=False),
        pa.field("embedding", pa.list_(pa.float32(), embedding_dim), nullable=False),
        pa.field("encoder_id", pa.string(), nullable=False),
        pa.field("pipeline_version", pa.string(), nullable=False),
        pa.field("config_hash", pa.string(), nullable=False),
        pa.field("created_at", pa.timestamp("us", tz="UTC"), nullable=False),
    ]
    fields = [f.with_metadata({"doc": _FIELDS_DOC[f.name]}) for f in fields]
    return pa.schema(fields, metadata={"format_version": FORMAT_VERSION, "embedding_dim": str(embedding_dim)})


REJECT_SCHEMA = pa.schema(
    [
        pa.field("source_uri", pa.string(), nullable=False),
        pa.field("source_hash", pa.string()),
        pa.field("category", pa.string()),
        pa.field("stage", pa.string(), nullable=False),
        pa.field("reason", pa.string(), nullable=False),
        pa.field("frame", pa.int32()),
        pa.field("detail", pa.string()),
        pa.field("created_at", pa.timestamp("us", tz="UTC"), nullable=False),
    ]
)

SOURCE_SCHEMA = pa.schema(
    [
        pa.field("source_uri", pa.string(), nullable=False),
        pa.field("source_hash", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("records", pa.int32(), nullable=False),
        pa.field("events", pa.int32(), nullable=False),
        pa.field("rejected", pa.int32(), nullable=False),
        pa.field("config_hash", pa.string(), nullable=False),
        pa.field("pipeline_version", pa.string(), nullable=False),
        pa.field("detector", pa.string()),
        pa.field("encoder_id", pa.string()),
        pa.field("created_at", pa.timestamp("us", tz="UTC"), nullable=False),
        # 1.1: what the per-event labels of this build depend on (annotation segments, kept nouns); null or
        # empty when the category came with the source (--category, a labels file)
        pa.field("labels_hash", pa.string()),
    ]
)

#: One row per committed batch of a long source still being built (format 1.1): every event with
#: F_j < upto_frame is in the store; records and rejected count everything committed so far. A build
#: that finds a row for its own (source, config, detector, encoder, labels) resumes from upto_frame;
#: its final commit writes the sources row.
PROGRESS_SCHEMA = pa.schema(
    [
        pa.field("source_uri", pa.string(), nullable=False),
        pa.field("source_hash", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("config_hash", pa.string(), nullable=False),
        pa.field("pipeline_version", pa.string(), nullable=False),
        pa.field("detector", pa.string(), nullable=False),
        pa.field("encoder_id", pa.string(), nullable=False),
        pa.field("labels_hash", pa.string(), nullable=False),
        pa.field("upto_frame", pa.int64(), nullable=False),
        pa.field("events_done", pa.int32(), nullable=False),
        pa.field("events", pa.int32(), nullable=False),
        pa.field("records", pa.int32(), nullable=False),
        pa.field("rejected", pa.int32(), nullable=False),
        pa.field("created_at", pa.timestamp("us", tz="UTC"), nullable=False),
    ]
)


def utcnow() -> datetime:
    return datetime.now(UTC)


def record_id(category: str, source_hash: str, frame_contact: int, frame_clear: int, points, crop: bytes) -> str:
    """Content hash of a record: the same inputs give the same id, so appends are idempotent."""
    h = hashlib.sha256()
    h.update(category.encode())
    h.update(b"\0" + source_hash.encode())
    h.update(f"\0{int(frame_contact)}\0{int(frame_clear)}\0".encode())
    h.update(np.asarray(points, dtype=np.float32).round(3).tobytes())
    h.update(hashlib.sha256(crop).digest())
    return h.hexdigest()[:32]


def make_record(
    *,
    category: str,
    crop: bytes,
    crop_format: str,
    crop_size: tuple[int, int],
    crop_box,
    contact_points,
    source_uri: str,
    source_hash: str,
    frame_contact: int,
    frame_clear: int,
    hand_side: str,
    contact_state: str,
    blur_score: float,
    homography_inliers: int,
    reprojection_error: float,
    detector: str,
    embedding,
    encoder_id: str,
    config_hash: str,
    contact_mean=None,
    created_at: datetime | None = None,
    pipeline_version: str = PIPELINE_VERSION,
) -> dict:
    """Build one record dict with its content-hash id; validates what a writer could get wrong."""
    if hand_side not in HAND_SIDES:
        raise ValueError(f"hand_side must be one of {HAND_SIDES}, got {hand_side!r}")
    if contact_state not in CONTACT_STATES:
        raise ValueError(f"contact_state must be one of {CONTACT_STATES}, got {contact_state!r}")
    pts = np.asarray(contact_points, dtype=np.float32).reshape(-1, 2)
    mean = pts.mean(axis=0) if contact_mean is None else np.asarray(contact_mean, dtype=np.float32)
    emb = np.asarray(embedding, dtype=np.float32).reshape(-1)
    category = category.strip().lower()
    return {
        "id": record_id(category, source_hash, frame_contact, frame_clear, pts, crop),
        "category": category,
        "crop": bytes(crop),
        "crop_format": crop_format,
        "crop_width": int(crop_size[0]),
        "crop_height": int(crop_size[1]),
        "crop_box": [float(v) for v in crop_box],
        "contact_points": pts.tolist(),
        "contact_mean": mean.tolist(),
        "source_uri": str(source_uri),
        "source_hash": source_hash,
        "frame_contact": int(frame_contact),
        "frame_clear": int(frame_clear),
        "hand_side": hand_side,
        "contact_state": contact_state,
        "blur_score": float(blur_score),
        "homography_inliers": int(homography_inliers),
        "reprojection_error": float(reprojection_error),
        "detector": detector,
        "embedding": emb,
        "encoder_id": encoder_id,
        "pipeline_version": pipeline_version,
        "config_hash": config_hash,
        "created_at": created_at or utcnow(),
    }


# ---------------------------------------------------------------- JSON Schema generation
def _json_type(t: pa.DataType, embedding_dim_note: bool = False) -> dict:
    if pa.types.is_string(t):
        return {"type": "string"}
    if pa.types.is_binary(t):
        return {"type": "string", "contentEncoding": "base64", "description": "binary"}
    if pa.types.is_integer(t):
        return {"type": "integer", "arrow": str(t)}
    if pa.types.is_floating(t):
        return {"type": "number", "arrow": str(t)}
    if pa.types.is_timestamp(t):
        return {"type": "string", "format": "date-time", "arrow": str(t)}
    if pa.types.is_fixed_size_list(t):
        d = {"type": "array", "items": _json_type(t.value_type), "minItems": t.list_size, "maxItems": t.list_size}
        return d
    if pa.types.is_list(t):
        return {"type": "array", "items": _json_type(t.value_type)}
    raise TypeError(f"no JSON Schema type for {t}")


def memory_record_json_schema() -> dict:
    """JSON Schema of a memory record (embedding size left to ``meta/info.json``)."""
    schema = memory_schema(512)
    props = {}
    for f in schema:
        d = _json_type(f.type)
        if f.name == "embedding":
            d.pop("minItems"), d.pop("maxItems")
            d["description"] = _FIELDS_DOC["embedding"] + "; its size is meta/info.json embedding_dim"
        else:
            d["description"] = _FIELDS_DOC[f.name]
        props[f.name] = d
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "robo-abc/memory_record.v1.json",
        "title": "Robo-ABC affordance memory record",
        "description": "One row of memory/category=<name>/part-*.parquet. Generated from "
        "abc_memory/store/schema.py; do not edit by hand.",
        "x-format-version": FORMAT_VERSION,
        "type": "object",
        "required": [f.name for f in schema if not f.nullable],
        "properties": props,
        "additionalProperties": False,
    }


def detections_json_schema() -> dict:
    """JSON Schema of one line of a detections JSON Lines file."""
    box = {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4,
           "description": "[x1, y1, x2, y2] in pixels of the frame"}
    hand = {
        "type": "object",
        "required": ["box", "side", "state"],
        "properties": {
            "box": box,
            "score": {"type": "number", "minimum": 0, "maximum": 1},
            "side": {"enum": list(HAND_SIDES)},
            "state": {"enum": list(CONTACT_STATES), "description": "contact state (Shan et al. 2020)"},
            "offset": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
                       "description": "vector (px) from the hand box centre towards the held object"},
        },
        "additionalProperties": False,
    }
    obj = {
        "type": "object",
        "required": ["box"],
        "properties": {"box": box, "score": {"type": "number", "minimum": 0, "maximum": 1}},
        "additionalProperties": False,
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "robo-abc/detections.v1.json",
        "title": "Robo-ABC per-frame hand-object detections (one JSON object per line)",
        "description": "Generated from abc_memory/store/schema.py; do not edit by hand. "
        "frame is the 0-based index of the frame in its source and names that frame whatever else the "
        "source holds: the frame-th frame of a video or MCAP image topic; for EPIC-style frame folders and "
        "frame tars the file frame_<frame + 1>.jpg (frame_0000016827.jpg is frame 16826), so a folder of a "
        "segment, of every Nth frame or with gaps is matched by number; frames the folder lacks are reported, "
        "not fatal. EPIC HOA pickles name the same file by frame_number = frame + 1. Boxes made at another "
        "resolution (width, height) are rescaled to the frames.",
        "type": "object",
        "required": ["frame", "width", "height", "hands", "objects"],
        "properties": {
            "frame": {"type": "integer", "minimum": 0},
            "width": {"type": "integer", "minimum": 1},
            "height": {"type": "integer", "minimum": 1},
            "hands": {"type": "array", "items": hand},
            "objects": {"type": "array", "items": obj},
        },
        "additionalProperties": False,
    }


def annotations_json_schema() -> dict:
    """JSON Schema of one segment of the plain per-segment annotations (JSON Lines, or CSV columns)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "robo-abc/annotations.v1.json",
        "title": "Robo-ABC per-segment labels (one JSON object per line, or a CSV with these columns)",
        "description": "Generated from abc_memory/store/schema.py; do not edit by hand. A contact event takes "
        "the category of the segment of its video that contains its first contact frame F_j. Frames are "
        "0-based frame indices as in the detections JSON Lines (frame folders: file frame_<index + 1>.jpg), "
        "both ends inclusive; segments of one video must not overlap. Categories are folder-safe names: "
        "EPIC-style keys 'board:chopping' map to 'chopping_board' (modifiers first, joined by '_'). "
        "EPIC-KITCHENS-100 action CSVs (EPIC_100_train.csv, 1-based frames, overlapping actions) are read "
        "as published instead; see abc_memory/labels/annotations.py.",
        "type": "object",
        "required": ["video", "start_frame", "stop_frame", "category"],
        "properties": {
            "video": {"type": "string", "minLength": 1,
                      "description": "the source's name: a video file's stem (P01_01), a frame folder's or "
                      "tar's name, a synthetic clip id, or a path"},
            "start_frame": {"type": "integer", "minimum": 0},
            "stop_frame": {"type": "integer", "minimum": 0, "description": ">= start_frame, inclusive"},
            "category": {"type": "string", "minLength": 1},
        },
        "additionalProperties": True,
    }


GENERATED = {
    "memory_record.v1.json": memory_record_json_schema,
    "detections.v1.json": detections_json_schema,
    "annotations.v1.json": annotations_json_schema,
}


def render(fn) -> str:
    return json.dumps(fn(), indent=2, sort_keys=False) + "\n"


def write_schemas(folder: str | Path) -> None:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, fn in GENERATED.items():
        (folder / name).write_text(render(fn))


def packaged_schema(name: str) -> dict:
    """A JSON Schema as shipped inside the package (``abc_memory/store/schemas/``), installed or not."""
    from importlib import resources

    if name not in GENERATED:
        raise KeyError(f"no schema {name!r}; there are {', '.join(sorted(GENERATED))}")
    return json.loads((resources.files("abc_memory.store") / "schemas" / name).read_text())


if __name__ == "__main__":  # python -m abc_memory.store.schema [DIR]: the packaged copy and the published one
    if len(sys.argv) > 1:
        write_schemas(sys.argv[1])
    else:
        write_schemas(Path(__file__).resolve().parent / "schemas")
        write_schemas(Path(__file__).resolve().parents[2] / "schemas")
