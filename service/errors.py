"""The one error shape: ``{"error": {"code", "message", "details": [{"path", "message"}]}}``."""

from __future__ import annotations


class ApiError(Exception):
    """An error answered to the client as ``status`` with the one error shape."""

    def __init__(self, status: int, code: str, message: str,
                 details: list[dict[str, str]] | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.code, self.message = status, code, message
        self.details = details or []
        self.headers = headers or {}

    def body(self) -> dict:
        return {"error": {"code": self.code, "message": self.message, "details": self.details}}


def not_found(kind: str, ident: str) -> ApiError:
    return ApiError(404, "not_found", f"no {kind} with id {ident!r}",
                    [{"path": "id", "message": f"unknown {kind} id"}])


def pydantic_path(loc: tuple, prefix: str = "") -> str:
    """``("grid", "demos", 1)`` -> ``grid.demos[1]``."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "(body)"
