"""Fixtures of the eval tests (the data helpers live in eval_data.py)."""

import pytest

from tests.support.eval_data import fakes, make_foreign_dataset


@pytest.fixture
def foreign_data(tmp_path):
    root = tmp_path / "agd"
    return root, make_foreign_dataset(root)


@pytest.fixture
def fake_store(tmp_path):
    return fakes.build_fake_store(tmp_path)
