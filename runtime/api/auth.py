"""Access control: an optional bearer token, compared in constant time.

The threat it covers: anyone who can reach the port (a shared lab network, a
robot's Wi-Fi) querying the memory, reading its crops, or loading the server.
It does not encrypt: across an untrusted network put TLS in front (a reverse
proxy), since the token travels in a header.

The token comes from a file (``--token-file``; one line, surrounding whitespace
dropped) or the environment variable :data:`TOKEN_ENV`; it is never part of a
config file or a stored config. ``/`` (the browser page's static files),
``/v1/health`` and ``/v1/ready`` stay open so that a load balancer and the page
itself can load (without the token they say only whether the server is up and
ready, not what it holds); every other route needs ``Authorization: Bearer <token>``.
"""

from __future__ import annotations

import hmac
import os
from pathlib import Path

from fastapi import Request

from abc_memory.errors import UserError
from runtime.api.errors import ApiError

TOKEN_ENV = "ROBO_ABC_API_TOKEN"
MIN_TOKEN_CHARS = 16
_LOOPBACK = {"127.0.0.1", "::1", "localhost"}


def load_token(token_file: str | os.PathLike | None = None, env: dict | None = None) -> bytes | None:
    """The token from ``token_file``, else from env ``ROBO_ABC_API_TOKEN``, else None (no access control)."""
    env = os.environ if env is None else env
    if token_file:
        p = Path(token_file).expanduser()
        try:
            raw = p.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise UserError(f"--token-file {p}: cannot read it ({exc.strerror or exc})") from None
        where = f"--token-file {p}"
    elif env.get(TOKEN_ENV):
        raw, where = env[TOKEN_ENV].strip(), f"env {TOKEN_ENV}"
    else:
        return None
    if len(raw) < MIN_TOKEN_CHARS:
        raise UserError(f"{where}: the token has {len(raw)} characters; use at least {MIN_TOKEN_CHARS} "
                        "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    return raw.encode()


def is_loopback(host: str) -> bool:
    h = host.strip().strip("[]").lower()
    return h in _LOOPBACK or h.startswith("127.")


def check_bind(host: str, token: bytes | None) -> None:
    """Refuse to listen beyond loopback without a token."""
    if not is_loopback(host) and token is None:
        raise UserError(f"--host {host}: serving beyond loopback needs a bearer token "
                        f"(--token-file FILE or env {TOKEN_ENV}); anyone who can reach the port could query "
                        "the memory otherwise")


def authorized(request: Request) -> bool:
    """Whether the request may see data: no token is set, or it carries the right one."""
    expected: bytes | None = getattr(request.app.state, "token", None)
    if expected is None:
        return True
    scheme, _, cred = request.headers.get("authorization", "").partition(" ")
    given = cred.strip().encode() if scheme.lower() == "bearer" else b""
    return hmac.compare_digest(given, expected)


def require_token(request: Request) -> None:
    """FastAPI dependency: 401 unless the request carries the app's token (when one is set).

    A missing and a wrong token get the same answer, so a client learns nothing from it."""
    if not authorized(request):
        raise ApiError(401, "unauthorized", "a valid bearer token is required (Authorization: Bearer <token>)",
                       headers={"WWW-Authenticate": 'Bearer realm="robo-abc"'})
