"""``kafo-tuner serve``: the REST API and the web pages, with jobs run in worker processes."""

from __future__ import annotations

import argparse
import dataclasses


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` sub-command."""
    p = subparsers.add_parser(
        "serve", help="run the REST API and the web form (http://127.0.0.1:8000 by default)",
        description="Run the REST API (/v1, docs at /docs) and the physiotherapist's web page (/). "
                    "Options override the environment: KAFO_DATABASE_URL, KAFO_DASK_SCHEDULER, "
                    "KAFO_CACHE_DIR, KAFO_WORKERS, KAFO_CONCURRENT_JOBS, KAFO_JOB_LEASE_S.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument("--workers", type=int, default=None,
                   help="prediction worker processes (default KAFO_WORKERS or the number of CPUs; 0 = API only)")
    p.add_argument("--database-url", default=None, help="SQLAlchemy URL of the job database (KAFO_DATABASE_URL)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 "
                                                     "(KAFO_DASK_SCHEDULER)")
    p.add_argument("--cache-dir", default=None, help="results cache directory (KAFO_CACHE_DIR)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Start uvicorn with the app until interrupted."""
    import os
    from pathlib import Path

    import uvicorn

    if not 0 < args.port < 65536:
        raise ValueError(f"--port {args.port}: must be between 1 and 65535")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers {args.workers}: must be 0 (API only) or more")
    if args.cache_dir:
        os.environ["KAFO_CACHE_DIR"] = str(Path(args.cache_dir).expanduser())  # also seen by worker processes
    from api.app import create_app
    from api.config import Settings

    settings = Settings.from_env()
    changes: dict = {}
    if args.workers is not None:
        changes["workers"] = args.workers
    if args.database_url:
        changes["database_url"] = args.database_url
    if args.scheduler:
        changes["dask_scheduler"] = args.scheduler
    settings = dataclasses.replace(settings, **changes)
    print(f"kafo-tuner serve: http://{args.host}:{args.port}/ (API docs at /docs); jobs in {settings.database_url}; "
          f"results cache {settings.cache_dir}; "
          + (f"Dask scheduler {settings.dask_scheduler}" if settings.dask_scheduler
             else f"{settings.workers} worker process(es)" if settings.workers else "API only (no workers)"),
          flush=True)
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level=args.log_level)
    return 0
