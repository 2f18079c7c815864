"""Fixtures of the flow tests: one Prefect test harness (ephemeral API) for the session, its start-up being
the slow part."""

import pytest


@pytest.fixture(scope="session")
def prefect_api():
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=90):
        from prefect.settings import PREFECT_API_URL

        yield PREFECT_API_URL.value()
