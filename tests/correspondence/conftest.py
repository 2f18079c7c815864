"""Fixtures of the correspondence tests: synthetic crops and a tiny Stable Diffusion folder."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def tiny_sd_path(tmp_path_factory):
    from corr_tiny_sd import build_tiny_sd

    return build_tiny_sd(tmp_path_factory.mktemp("tiny-sd"))
