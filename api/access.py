"""Who may use the service: bearer tokens (one from the environment, or a file of name -> hash).

A token file holds either one token (a mounted secret: the whole file, client name ``default``) or
lines ``NAME:SHA256HEX`` (``kafo-tuner token NAME`` prints a new token and its line); ``#`` starts a
comment. Tokens are compared as SHA-256 digests with ``secrets.compare_digest``. Without any token
the service is open (loopback only) and every client is ``default``.
"""

from __future__ import annotations

import hashlib
import ipaddress
import os
import re
import secrets
from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

DEFAULT_CLIENT = "default"
TOKEN_ENV, TOKEN_FILE_ENV = "KAFO_API_TOKEN", "KAFO_API_TOKEN_FILE"
_LINE = re.compile(r"^(?P<name>[A-Za-z0-9_.@-]{1,64})\s*:\s*(?P<hash>[0-9a-fA-F]{64})$")
MIN_TOKEN_CHARS = 16

bearer = HTTPBearer(auto_error=False, description="A token from the service's operator (KAFO_API_TOKEN or the "
                                                  "token file); not needed when the service runs open on loopback.")


def token_hash(token: str) -> str:
    """SHA-256 hex digest of a token (what a token file stores)."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_token() -> str:
    """A fresh random token (256 bits, URL-safe)."""
    return secrets.token_urlsafe(32)


def _check_raw(token: str, where: str) -> str:
    token = token.strip()
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
        raise ValueError(f"{where}: a token needs at least {MIN_TOKEN_CHARS} characters and no spaces")
    return token


def load_token_file(path: str | os.PathLike[str]) -> dict[str, str]:
    """Client name -> token hash from a token file (ValueError naming the file and line when malformed)."""
    p = Path(path).expanduser()
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"token file {p}: cannot be read ({exc.__class__.__name__}: {exc})") from None
    lines = [(i, ln.strip()) for i, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"token file {p}: holds no token")
    if len(lines) == 1 and not _LINE.match(lines[0][1]):
        return {DEFAULT_CLIENT: token_hash(_check_raw(lines[0][1], f"token file {p}"))}
    out: dict[str, str] = {}
    for i, ln in lines:
        m = _LINE.match(ln)
        if m is None:
            raise ValueError(f"token file {p}, line {i}: expected NAME:SHA256HEX (kafo-tuner token NAME prints one)")
        if m["name"] in out:
            raise ValueError(f"token file {p}, line {i}: client {m['name']!r} is listed twice")
        out[m["name"]] = m["hash"].lower()
    return out


def tokens_from_env() -> dict[str, str]:
    """Tokens from KAFO_API_TOKEN_FILE, else KAFO_API_TOKEN (client ``default``), else none."""
    path = os.environ.get(TOKEN_FILE_ENV)
    if path:
        return load_token_file(path)
    raw = os.environ.get(TOKEN_ENV)
    if raw:
        return {DEFAULT_CLIENT: token_hash(_check_raw(raw, TOKEN_ENV))}
    return {}


def is_loopback(host: str) -> bool:
    """True for localhost and loopback addresses (127.0.0.0/8, ::1)."""
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def match_token(tokens: dict[str, str], presented: str) -> str | None:
    """The client whose token this is, or None (every stored hash compared, in constant time)."""
    digest = token_hash(presented)
    found = None
    for name, stored in tokens.items():
        if secrets.compare_digest(digest, stored):
            found = name
    return found


async def current_client(request: Request,
                         credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> str:
    """The calling client's name; 401 without a valid bearer token when tokens are configured (async: no
    thread-pool hop for a hash and a compare)."""
    tokens: dict[str, str] = request.app.state.settings.tokens
    if not tokens:
        return DEFAULT_CLIENT
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(401, "a bearer token is required (Authorization: Bearer TOKEN)",
                            headers={"WWW-Authenticate": "Bearer"})
    name = match_token(tokens, credentials.credentials)
    if name is None:
        raise HTTPException(401, "the token is not valid", headers={"WWW-Authenticate": 'Bearer error="invalid_token"'})
    return name


Client = Annotated[str, Depends(current_client)]
