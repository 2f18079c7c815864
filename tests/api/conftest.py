"""Fixtures for the API tests: a rendered tool scene and a tiny real store of its crops."""

from __future__ import annotations

import pytest

from abc_memory.store import MemoryStore
from runtime.sim.primitives import ToolSpec, render_tool_scene
from tests.support.api_helpers import crop_record, handle_points


@pytest.fixture(scope="session")
def tool_scene():
    return render_tool_scene(ToolSpec())


@pytest.fixture(scope="session")
def store_dir(tmp_path_factory, tool_scene):
    from abc_memory.encoders import get_encoder

    enc = get_encoder("default")
    root = tmp_path_factory.mktemp("api_store") / "store"
    store = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    recs = [crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=i), "hammer", f"{i}")
            for i in range(2)]
    store.append(recs)
    return root
