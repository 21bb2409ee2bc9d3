"""``kafo-tuner serve``: the REST API and the web pages, with jobs run in worker processes; ``kafo-tuner token``.

Beyond loopback the service needs a token (KAFO_API_TOKEN, or --token-file / KAFO_API_TOKEN_FILE);
on loopback it may run open. Bad addresses, URLs, files and directories end with one line and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import socket
from pathlib import Path

from .main import writable_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` and ``token`` sub-commands."""
    p = subparsers.add_parser(
        "serve", help="run the REST API and the web form (http://127.0.0.1:8000 by default)",
        description="Run the REST API (/v1, docs at /docs) and the physiotherapist's web page (/). "
                    "Options override the environment: KAFO_DATABASE_URL, KAFO_DASK_SCHEDULER, "
                    "KAFO_CACHE_DIR, KAFO_WORKERS, KAFO_CONCURRENT_JOBS, KAFO_JOB_LEASE_S, KAFO_API_TOKEN, "
                    "KAFO_API_TOKEN_FILE, KAFO_ALLOWED_HOSTS, KAFO_MAX_ACTIVE_JOBS, KAFO_MAX_BODY_BYTES, "
                    "KAFO_RETENTION_DAYS. Beyond loopback a token is required.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--workers", type=int, default=None,
                   help="prediction worker processes (default KAFO_WORKERS or the number of CPUs; 0 = API only)")
    p.add_argument("--database-url", default=None, help="SQLAlchemy URL of the job database (KAFO_DATABASE_URL)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 "
                                                     "(KAFO_DASK_SCHEDULER)")
    p.add_argument("--cache-dir", default=None, help="results cache directory (KAFO_CACHE_DIR)")
    p.add_argument("--token-file", default=None, metavar="FILE",
                   help="bearer tokens: one token, or lines NAME:SHA256 (kafo-tuner token NAME); "
                        "KAFO_API_TOKEN_FILE, or one token in KAFO_API_TOKEN")
    p.add_argument("--allowed-hosts", default=None, metavar="NAMES",
                   help="comma-separated Host header names served (KAFO_ALLOWED_HOSTS; default: localhost, "
                        "127.0.0.1, ::1, and beyond loopback the bound address and this machine's names)")
    p.add_argument("--retention-days", type=float, default=None, metavar="DAYS",
                   help="delete finished jobs and their results after DAYS (KAFO_RETENTION_DAYS; default: keep)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=cmd_serve)

    t = subparsers.add_parser("token", help="print a new API token and its token-file line",
                              description="Print a new random token for a client NAME and the NAME:SHA256 line "
                                          "to append to the service's token file (the file keeps only hashes).")
    t.add_argument("name", help="client name (letters, digits, . _ @ -; at most 64)")
    t.set_defaults(func=cmd_token)


def cmd_token(args: argparse.Namespace) -> int:
    """Print a token and its file line."""
    import re

    from api.access import new_token, token_hash

    if not re.fullmatch(r"[A-Za-z0-9_.@-]{1,64}", args.name):
        raise ValueError(f"client name {args.name!r}: use at most 64 letters, digits or . _ @ -")
    token = new_token()
    print(f"token for {args.name} (give it to the client; it is not stored): {token}")
    print(f"line for the token file:\n{args.name}:{token_hash(token)}")
    return 0


def default_allowed_hosts(host: str) -> tuple[str, ...]:
    """Loopback names, plus beyond loopback the bound address and this machine's names."""
    from api.access import is_loopback

    names = ["localhost", "127.0.0.1", "[::1]"]
    if not is_loopback(host):
        if host not in ("0.0.0.0", "::", ""):
            names.append(host)
        for name in {socket.gethostname(), socket.getfqdn()}:
            if name and name not in names:
                names.append(name)
    return tuple(names)


def check_database_url(url: str) -> None:
    """ValueError for a URL SQLAlchemy cannot parse, a driver that is not installed, or an SQLite file path
    that cannot be made."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    try:
        parsed = make_url(url)
    except ArgumentError:
        raise ValueError(f"--database-url {url!r}: not a database URL (e.g. sqlite:////var/lib/kafo/jobs.db)") \
            from None
    try:
        parsed.get_dialect()
    except NoSuchModuleError:
        raise ValueError(f"--database-url {_shown(url)!r}: no database driver {parsed.drivername!r} is installed") from None
    except ImportError as exc:
        raise ValueError(f"--database-url {_shown(url)!r}: the driver cannot be imported ({exc})") from None
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        path = Path(parsed.database).expanduser()
        if path.is_dir():
            raise ValueError(f"--database-url {_shown(url)!r}: {path} is a directory")
        ancestor = path.parent
        while not ancestor.exists():
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise ValueError(f"--database-url {_shown(url)!r}: {ancestor} is a file, not a directory")
        writable_dir(path.parent, f"--database-url {_shown(url)!r}: folder", create=False)


def _shown(url: str) -> str:
    """The URL with any password masked."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _open_store(url: str) -> None:
    """Open (and create) the job database once, so a database that cannot be used stops the start."""
    from sqlalchemy.exc import SQLAlchemyError

    from api.jobs import JobStore

    try:
        JobStore(url).engine.dispose()
    except (SQLAlchemyError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"--database-url {_shown(url)!r}: cannot be opened ({first})") from None


def cmd_serve(args: argparse.Namespace) -> int:
    """Check the configuration, then start uvicorn with the app until interrupted."""
    import uvicorn

    from api.access import is_loopback, load_token_file

    if not 0 < args.port < 65536:
        raise ValueError(f"--port {args.port}: must be between 1 and 65535")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers {args.workers}: must be 0 (API only) or more")
    if args.retention_days is not None and not args.retention_days > 0:
        raise ValueError(f"--retention-days {args.retention_days:g}: must be more than 0")
    os.umask(0o077)  # database, results and figures readable by this user only (worker processes inherit it)
    cache_env = args.cache_dir or os.environ.get("KAFO_CACHE_DIR")
    if cache_env:
        os.environ["KAFO_CACHE_DIR"] = str(writable_dir(cache_env, "--cache-dir"))  # also seen by workers
    from api.config import Settings

    settings = Settings.from_env()
    changes: dict = {}
    if args.workers is not None:
        changes["workers"] = args.workers
    if args.database_url:
        changes["database_url"] = args.database_url
    if args.scheduler:
        changes["dask_scheduler"] = args.scheduler
    if args.token_file:
        changes["tokens"] = load_token_file(args.token_file)
    if args.retention_days is not None:
        changes["retention_days"] = args.retention_days
    hosts = args.allowed_hosts or os.environ.get("KAFO_ALLOWED_HOSTS")
    changes["allowed_hosts"] = (tuple(h.strip() for h in hosts.split(",") if h.strip()) if hosts
                                else default_allowed_hosts(args.host))
    settings = dataclasses.replace(settings, **changes)
    if not settings.tokens and not is_loopback(args.host):
        raise ValueError(f"--host {args.host}: beyond loopback the service needs a token; set KAFO_API_TOKEN or "
                         "give --token-file (kafo-tuner token NAME makes one)")
    check_database_url(settings.database_url)
    if not settings.cache_dir.exists():
        writable_dir(settings.cache_dir, "--cache-dir")
    _open_store(settings.database_url)
    from api.app import create_app

    access = (f"token required ({len(settings.tokens)} client(s))" if settings.tokens
              else "OPEN: no token, any program on this machine can use it (loopback only)")
    print(f"kafo-tuner serve: http://{args.host}:{args.port}/ (API docs at /docs); access {access}; "
          f"hosts {', '.join(settings.allowed_hosts)}; jobs in {_shown(settings.database_url)}; "
          f"results cache {settings.cache_dir}; "
          + (f"Dask scheduler {settings.dask_scheduler}" if settings.dask_scheduler
             else f"{settings.workers} worker process(es)" if settings.workers else "API only (no workers)"),
          flush=True)
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level=args.log_level)
    return 0
