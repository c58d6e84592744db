"""Bearer-token access control for the memory's HTTP API, as FastAPI dependencies.

The token comes from config or from the environment (`OCC4M_API_TOKEN`, or a file named by
`OCC4M_API_TOKEN_FILE`). Mutating endpoints (POST /reset,
configuration) depend on `TokenAuth.write`: they answer 401 without a matching `Authorization: Bearer
<token>` header, and also when no token is configured at all, so a deployment that forgot to set one is
closed, not open. Read endpoints depend on `TokenAuth.read`, which checks the same token only when
`protect_reads` is set (`OCC4M_API_PROTECT_READS=1`). Tokens are compared in constant time.

    auth = TokenAuth.from_env()
    app.post("/reset", dependencies=[Depends(auth.write)])(...)
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import HTTPException, Security, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

TOKEN_ENV = "OCC4M_API_TOKEN"
#: A file holding the token (Docker/Kubernetes secrets), read when OCC4M_API_TOKEN is not set.
TOKEN_FILE_ENV = "OCC4M_API_TOKEN_FILE"
PROTECT_READS_ENV = "OCC4M_API_PROTECT_READS"

#: The OpenAPI security scheme every protected route declares (`bearerAuth`).
bearer = HTTPBearer(auto_error=False, scheme_name="bearerAuth", description=f"the token in ${TOKEN_ENV}")


def _truthy(value: str | None) -> bool:
    return (value or "").strip().lower() in {"1", "true", "yes", "on"}


@dataclass(frozen=True)
class TokenAuth:
    """The API token and whether reads need it too."""

    token: str | None = None
    protect_reads: bool = False

    def __post_init__(self) -> None:
        if self.token is not None and len(self.token.strip()) < 16:
            raise ValueError(f"the API token must be at least 16 characters (set {TOKEN_ENV})")

    @classmethod
    def from_env(
        cls,
        token: str | None = None,
        protect_reads: bool | None = None,
        environ: Mapping[str, str] | None = None,
    ) -> TokenAuth:
        """Explicit arguments (from config or flags) win over the environment."""
        env = os.environ if environ is None else environ
        tok = token if token is not None else (env.get(TOKEN_ENV) or None)
        if tok is None and env.get(TOKEN_FILE_ENV):
            path = Path(env[TOKEN_FILE_ENV])
            try:
                tok = path.read_text().strip() or None
            except OSError as exc:
                raise ValueError(
                    f"cannot read the API token file {path} ({TOKEN_FILE_ENV}): {exc.strerror}"
                ) from None
        reads = protect_reads if protect_reads is not None else _truthy(env.get(PROTECT_READS_ENV))
        return cls(tok.strip() if tok else None, reads)

    def _check(self, credentials: HTTPAuthorizationCredentials | None) -> None:
        challenge = {"WWW-Authenticate": "Bearer"}
        if self.token is None:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                f"this endpoint needs an API token and none is configured on the server (set {TOKEN_ENV})",
                headers=challenge,
            )
        if credentials is None or credentials.scheme.lower() != "bearer":
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing bearer token: send 'Authorization: Bearer <token>'",
                headers=challenge,
            )
        if not secrets.compare_digest(credentials.credentials.encode(), self.token.encode()):
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid bearer token", headers=challenge)

    def write(self, credentials: Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]) -> None:
        """Dependency of mutating endpoints: always needs the token."""
        self._check(credentials)

    @property
    def read(self) -> Callable[..., Any]:
        """Dependency of read endpoints: the token check when `protect_reads`, else nothing (so the OpenAPI
        spec marks exactly the protected routes)."""
        return self.write if self.protect_reads else _open


async def _open() -> None:  # a coroutine: no thread-pool hop on every open read
    return None
