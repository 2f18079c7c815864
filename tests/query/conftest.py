"""Fixtures of the query tests (the fakes live in query_fakes.py)."""

import pytest

from tests.support.query_fakes import build_fake_store


@pytest.fixture
def fake_store(tmp_path):
    return build_fake_store(tmp_path)
