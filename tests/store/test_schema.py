"""The published JSON Schema files are generated from the code's Arrow schema and must not drift."""

import json
from pathlib import Path

import pytest

from abc_memory.store import schema

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = ROOT / "schemas"


@pytest.mark.parametrize("folder", ["schemas", "abc_memory/store/schemas"])
@pytest.mark.parametrize("name", sorted(schema.GENERATED))
def test_schema_file_matches_code(name, folder):
    on_disk = (ROOT / folder / name).read_text()
    assert on_disk == schema.render(schema.GENERATED[name]), (
        f"{folder}/{name} drifted from abc_memory/store/schema.py; regenerate both copies with "
        "`python -m abc_memory.store.schema`"
    )
    assert schema.packaged_schema(name) == json.loads(on_disk)


def test_user_facing_views_sql_is_the_packaged_one():
    from abc_memory.store.sql import VIEWS_SQL

    assert (ROOT / "warehouse" / "views.sql").read_text() == VIEWS_SQL.read_text(), (
        "warehouse/views.sql differs from abc_memory/store/views.sql (the one the code reads): copy it over"
    )


def test_memory_json_schema_lists_every_arrow_field():
    js = json.loads((SCHEMAS / "memory_record.v1.json").read_text())
    arrow_names = schema.memory_schema(512).names
    assert list(js["properties"]) == arrow_names
    assert js["x-format-version"] == schema.FORMAT_VERSION


def test_detection_lines_validate_against_schema(tmp_path):
    from abc_memory.detections import FrameDetections, HandDetection, ObjectDetection

    det = FrameDetections(
        frame=3, width=456, height=256,
        hands=(HandDetection((1, 2, 30, 40), 0.9, "left", "portable_object", (5, -3)),),
        objects=(ObjectDetection((20, 20, 60, 70), 0.8),),
    )
    line = json.loads(det.to_line())
    js = json.loads((SCHEMAS / "detections.v1.json").read_text())
    assert set(js["required"]) <= set(line)
    assert set(line) <= set(js["properties"])
    assert set(line["hands"][0]) <= set(js["properties"]["hands"]["items"]["properties"])
    assert FrameDetections.from_json(line) == det


def test_record_id_is_content_hash():
    from abc_memory.store.testing import random_records

    a = random_records(3, seed=1)
    b = random_records(3, seed=1)
    assert [r["id"] for r in a] == [r["id"] for r in b]
    assert len({r["id"] for r in a}) == 3
