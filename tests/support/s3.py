"""A real S3-compatible server for tests: moto's server mode on loopback, started once per module."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

BUCKET = "robo-abc-test"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server():
    """A moto S3 server on loopback for this module, and the environment a client needs to reach it."""
    server = Path(sys.executable).with_name("moto_server")
    port = _free_port()
    proc = subprocess.Popen([str(server), "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    env = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}", "AWS_ACCESS_KEY_ID": "test",
           "AWS_SECRET_ACCESS_KEY": "test", "AWS_REGION": "us-east-1", "AWS_ALLOW_HTTP": "true"}
    import boto3

    client = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"], aws_access_key_id="test",
                          aws_secret_access_key="test", region_name="us-east-1")
    for _ in range(200):
        try:
            client.create_bucket(Bucket=BUCKET)
            break
        except Exception:  # noqa: BLE001 - the server is still starting
            if proc.poll() is not None:
                raise RuntimeError("moto_server exited at start") from None
            time.sleep(0.1)
    else:
        proc.kill()
        raise RuntimeError("moto_server did not answer within 20 s")
    yield env
    proc.kill()
    proc.wait()


@pytest.fixture
def s3_root(s3_server, monkeypatch, tmp_path_factory):
    """A fresh store URI in the bucket, with the client environment set (child processes inherit it)."""
    from abc_memory.store import location

    for k, v in s3_server.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("ROBO_ABC_RESULTS_DIR", str(tmp_path_factory.mktemp("prefect-results")))
    location._FS_CACHE.clear()  # a filesystem made for another server's endpoint
    yield f"s3://{BUCKET}/{uuid.uuid4().hex[:8]}/store"
    location._FS_CACHE.clear()
