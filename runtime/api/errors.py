"""The API's errors: every one is JSON ``{"error": {"code", "message"}}`` with a status that names it."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from abc_memory.errors import InputError, StoreError, UserError

log = logging.getLogger("robo_abc.api")


class ApiError(Exception):
    """An error the client is told about: status, a stable code, a message, optional headers
    (``Retry-After`` on 503, ``WWW-Authenticate`` on 401)."""

    def __init__(self, status: int, code: str, message: str, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.code, self.message = status, code, message
        self.headers = dict(headers or {})

    def __reduce__(self):  # raised in worker processes and re-raised here
        return (ApiError, (self.status, self.code, self.message, self.headers))


def error_response(status: int, code: str, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message}}, status_code=status, headers=headers)


def user_errors(fn, *a, **kw):
    """``fn(*a, **kw)`` with the library's errors turned into API errors (store: 503, input: 422)."""
    try:
        return fn(*a, **kw)
    except ApiError:
        raise
    except StoreError as exc:
        raise ApiError(503, "store_error", str(exc)) from None
    except (InputError, UserError, ValueError) as exc:
        raise ApiError(422, "bad_input", str(exc)) from None


def install_error_handlers(app: FastAPI) -> None:
    """JSON errors for ours, for request validation, for HTTP errors and, without a traceback, for bugs."""

    @app.exception_handler(ApiError)
    async def _api_error(_req: Request, exc: ApiError):
        return error_response(exc.status, exc.code, exc.message, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(_req: Request, exc: RequestValidationError):
        parts = []
        for e in exc.errors()[:5]:
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
            typ = e.get("type", "")
            msg = "unknown field" if typ == "extra_forbidden" else e.get("msg", "invalid")
            parts.append(f"{loc or 'body'}: {msg}")
        code = "unknown_field" if any(e.get("type") == "extra_forbidden" for e in exc.errors()) else "invalid_request"
        if any(e.get("type") == "json_invalid" for e in exc.errors()):
            code = "bad_json"
        return error_response(422, code, "; ".join(parts) or "invalid request")

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req: Request, exc: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return error_response(exc.status_code, code, str(exc.detail))

    @app.exception_handler(Exception)
    async def _unexpected(_req: Request, exc: Exception):
        log.exception("unexpected error")
        return error_response(500, "internal_error", f"unexpected {type(exc).__name__}; see the server log")
