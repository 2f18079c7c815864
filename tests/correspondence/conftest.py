"""Fixtures of the correspondence tests: synthetic crops and a tiny Stable Diffusion folder."""

import pytest


@pytest.fixture(scope="session")
def tiny_sd_path(tmp_path_factory):
    from tests.support.tiny_sd import build_tiny_sd

    return build_tiny_sd(tmp_path_factory.mktemp("tiny-sd"))
