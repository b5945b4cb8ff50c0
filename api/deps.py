"""Dependencies of the routes: the mission service and the bearer-token check."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.service import MissionService
from api.settings import Settings

bearer = HTTPBearer(auto_error=False, description="SWARMTRACK_API_TOKEN (or the mission "
                    "directory's generated api_token)")


def get_service(request: Request) -> MissionService:
    service: MissionService = request.app.state.service
    return service


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def token_ok(authorization: str | None, token: str) -> bool:
    """``Authorization: Bearer <token>`` (scheme case-insensitive), compared in constant time."""
    scheme, _, given = (authorization or "").partition(" ")
    if scheme.lower() != "bearer":
        given = ""
    return secrets.compare_digest(given.strip().encode(), token.encode())


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    """(Also declares the scheme in the OpenAPI; the app's middleware checks first.) 401 unless
    ``Authorization: Bearer <token>`` carries this station's token."""
    given = None if credentials is None else f"Bearer {credentials.credentials}"
    if not token_ok(given, request.app.state.token):
        raise HTTPException(401, "missing or invalid bearer token",
                            headers={"WWW-Authenticate": "Bearer"})


ServiceDep = Annotated[MissionService, Depends(get_service)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
