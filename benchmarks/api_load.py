"""Latency of job submission and status under concurrent clients (bounded load test on 127.0.0.1).

Starts ``kafo-tuner serve`` as an API-only instance (KAFO_WORKERS=0: jobs stay queued, so the
numbers are the API and its job database, not the solver) with a fresh SQLite database, then runs
``--clients`` concurrent clients, each submitting ``--rounds`` sweeps and polling each one's
status ``--polls`` times. Prints percentiles and stops the server.

    python benchmarks/api_load.py [--clients 50] [--rounds 5] [--polls 4] [--url http://127.0.0.1:PORT]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlparse

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from api.testing import running_server  # noqa: E402

BODY = {"subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [20, 30, 40, 50]},
        "mesh": "coarse"}
MAX_SECONDS = 300.0


def percentiles(values: list[float]) -> str:
    """p50 / p90 / p99 / max in milliseconds."""
    if not values:
        return "no samples"
    q = statistics.quantiles(values, n=100, method="inclusive")
    return (f"p50 {1000 * q[49]:7.1f} ms  p90 {1000 * q[89]:7.1f} ms  p99 {1000 * q[98]:7.1f} ms  "
            f"max {1000 * max(values):7.1f} ms  (n={len(values)})")


async def client(http: httpx.AsyncClient, rounds: int, polls: int, deadline: float,
                 submit: list[float], status: list[float], errors: list[str]) -> None:
    """One client: submit a sweep, poll it, repeat."""
    for _ in range(rounds):
        if time.monotonic() > deadline:
            return
        t0 = time.perf_counter()
        r = await http.post("/v1/sweeps", json=BODY)
        submit.append(time.perf_counter() - t0)
        if r.status_code != 202:
            errors.append(f"POST {r.status_code}")
            continue
        url = r.json()["url"]
        for _ in range(polls):
            t0 = time.perf_counter()
            s = await http.get(url)
            status.append(time.perf_counter() - t0)
            if s.status_code != 200:
                errors.append(f"GET {s.status_code}")


async def run(url: str, clients: int, rounds: int, polls: int) -> None:
    """All clients at once; print the figures."""
    submit: list[float] = []
    status: list[float] = []
    errors: list[str] = []
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, timeout=60.0, limits=limits) as http:
        await http.get("/v1/health")
        t0 = time.perf_counter()
        deadline = time.monotonic() + MAX_SECONDS
        await asyncio.gather(*(client(http, rounds, polls, deadline, submit, status, errors) for _ in range(clients)))
        wall = time.perf_counter() - t0
    n = len(submit) + len(status)
    print(f"{clients} concurrent clients, {len(submit)} submissions, {len(status)} status reads in {wall:.1f} s "
          f"({n / wall:.0f} requests/s), {len(errors)} errors {sorted(set(errors))}")
    print(f"POST /v1/sweeps      {percentiles(submit)}")
    print(f"GET  /v1/sweeps/{{id}} {percentiles(status)}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--rounds", type=int, default=5, help="submissions per client")
    p.add_argument("--polls", type=int, default=4, help="status reads per submission")
    p.add_argument("--url", default=None, help="use a running server on this machine instead of starting one")
    args = p.parse_args(argv)
    if args.url:
        host = urlparse(args.url).hostname
        if host not in ("127.0.0.1", "localhost", "::1"):
            p.error("--url must point at this machine (127.0.0.1 / localhost)")
        asyncio.run(run(args.url, args.clients, args.rounds, args.polls))
        return 0
    with tempfile.TemporaryDirectory(prefix="kafo-load-") as tmp:
        env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp}/jobs.db", "KAFO_CACHE_DIR": f"{tmp}/cache", "KAFO_WORKERS": "0"}
        with running_server(env, log=Path(tmp) / "serve.log") as server:
            print(f"server {server.url} (API only, SQLite in {tmp})")
            asyncio.run(run(server.url, args.clients, args.rounds, args.polls))
    return 0


if __name__ == "__main__":
    sys.exit(main())
