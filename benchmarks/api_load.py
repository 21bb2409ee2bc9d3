"""Latency of job submission and status under concurrent clients (bounded load test on 127.0.0.1).

Starts ``kafo-tuner serve`` as an API-only instance (KAFO_WORKERS=0: jobs stay queued, so the
numbers are the API and its job database, not the solver) with a fresh SQLite database and one
token per client (each client its own owner and quota), then runs ``--clients`` concurrent clients,
each submitting ``--rounds`` sweeps and polling each one's status ``--polls`` times, while a probe
reads /v1/health every 50 ms. With ``--during-solve`` the instance has one worker and a coarse
sweep solving while the clients run (cancelled afterwards). Prints percentiles and stops the server.

    python benchmarks/api_load.py [--clients 50] [--rounds 4] [--polls 4] [--during-solve]
    python benchmarks/api_load.py --url http://127.0.0.1:PORT [--token TOKEN]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlparse

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from api.access import new_token, token_hash  # noqa: E402
from api.testing import running_server  # noqa: E402

BODY = {"subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [20, 30, 40, 50]},
        "settings": {"mesh": "coarse"}}
MAX_SECONDS = 300.0


def percentiles(values: list[float]) -> str:
    """p50 / p95 / p99 / max in milliseconds."""
    if not values:
        return "no samples"
    q = statistics.quantiles(values, n=100, method="inclusive")
    return (f"p50 {1000 * q[49]:7.1f} ms  p95 {1000 * q[94]:7.1f} ms  p99 {1000 * q[98]:7.1f} ms  "
            f"max {1000 * max(values):7.1f} ms  (n={len(values)})")


async def client(http: httpx.AsyncClient, token: str | None, rounds: int, polls: int, deadline: float,
                 submit: list[float], status: list[float], errors: list[str]) -> None:
    """One client: submit a sweep, poll it, repeat."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    for _ in range(rounds):
        if time.monotonic() > deadline:
            return
        t0 = time.perf_counter()
        r = await http.post("/v1/sweeps", json=BODY, headers=headers)
        submit.append(time.perf_counter() - t0)
        if r.status_code != 202:
            errors.append(f"POST {r.status_code}")
            continue
        url = r.json()["url"]
        for _ in range(polls):
            t0 = time.perf_counter()
            s = await http.get(url, headers=headers)
            status.append(time.perf_counter() - t0)
            if s.status_code != 200:
                errors.append(f"GET {s.status_code}")


async def probe(http: httpx.AsyncClient, stop: asyncio.Event, health: list[float], errors: list[str]) -> None:
    """/v1/health every 50 ms until ``stop``."""
    while not stop.is_set():
        t0 = time.perf_counter()
        r = await http.get("/v1/health")
        health.append(time.perf_counter() - t0)
        if r.status_code != 200:
            errors.append(f"health {r.status_code}")
        await asyncio.sleep(0.05)


async def run(url: str, tokens: list[str | None], rounds: int, polls: int) -> int:
    """All clients at once (one per token); print the figures; return the number of errors."""
    submit: list[float] = []
    status: list[float] = []
    health: list[float] = []
    errors: list[str] = []
    clients = len(tokens)
    limits = httpx.Limits(max_connections=clients + 1, max_keepalive_connections=clients + 1)
    async with httpx.AsyncClient(base_url=url, timeout=60.0, limits=limits) as http:
        await http.get("/v1/health")
        t0 = time.perf_counter()
        deadline = time.monotonic() + MAX_SECONDS
        stop = asyncio.Event()
        prober = asyncio.create_task(probe(http, stop, health, errors))
        await asyncio.gather(*(client(http, t, rounds, polls, deadline, submit, status, errors) for t in tokens))
        stop.set()
        await prober
        wall = time.perf_counter() - t0
    n = len(submit) + len(status)
    print(f"{clients} concurrent clients, {len(submit)} submissions, {len(status)} status reads in {wall:.1f} s "
          f"({n / wall:.0f} requests/s), {len(errors)} errors {sorted(set(errors))}")
    print(f"POST /v1/sweeps      {percentiles(submit)}")
    print(f"GET  /v1/sweeps/{{id}} {percentiles(status)}")
    print(f"GET  /v1/health      {percentiles(health)}")
    return len(errors)


async def start_solve(url: str, token: str) -> str:
    """Submit a coarse sweep to the instance's worker and return once it is solving."""
    headers = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(base_url=url, timeout=30.0, headers=headers) as http:
        r = await http.post("/v1/sweeps", json={**BODY, "grid": {"k_a": [33]}})
        job = r.json()["url"]
        while (await http.get(job)).json()["status"] != "running":
            await asyncio.sleep(0.5)
        return job


async def cancel(url: str, token: str, job: str) -> None:
    """Cancel the solving sweep."""
    async with httpx.AsyncClient(base_url=url, timeout=30.0, headers={"Authorization": f"Bearer {token}"}) as http:
        await http.post(f"{job}/cancel")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--rounds", type=int, default=4, help="submissions per client (at most its quota, 4)")
    p.add_argument("--polls", type=int, default=4, help="status reads per submission")
    p.add_argument("--during-solve", action="store_true",
                   help="one worker, solving a coarse sweep while the clients run (a real solve: minutes of CPU)")
    p.add_argument("--url", default=None, help="use a running server on this machine instead of starting one")
    p.add_argument("--token", default=os.environ.get("KAFO_API_TOKEN"), help="with --url: the token of every client")
    args = p.parse_args(argv)
    if args.url:
        host = urlparse(args.url).hostname
        if host not in ("127.0.0.1", "localhost", "::1"):
            p.error("--url must point at this machine (127.0.0.1 / localhost)")
        return 1 if asyncio.run(run(args.url, [args.token] * args.clients, args.rounds, args.polls)) else 0
    tokens = [new_token() for _ in range(args.clients + 1)]
    with tempfile.TemporaryDirectory(prefix="kafo-load-") as tmp:
        (Path(tmp) / "tokens").write_text("".join(f"client-{i}:{token_hash(t)}\n" for i, t in enumerate(tokens)))
        env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp}/jobs.db", "KAFO_CACHE_DIR": f"{tmp}/cache",
               "KAFO_WORKERS": "1" if args.during_solve else "0", "KAFO_API_TOKEN_FILE": f"{tmp}/tokens",
               "KAFO_MAX_ACTIVE_JOBS": str(max(4, args.rounds))}
        if args.during_solve:
            env["KAFO_CACHE_DIR"] = os.environ.get("KAFO_CACHE_DIR", env["KAFO_CACHE_DIR"])
        with running_server(env, log=Path(tmp) / "serve.log") as server:
            job = asyncio.run(start_solve(server.url, tokens[-1])) if args.during_solve else None
            print(f"server {server.url} ({'one worker, solving ' + job if job else 'API only'}, SQLite in {tmp}, "
                  f"{args.clients} clients with their own tokens)")
            n_errors = asyncio.run(run(server.url, tokens[:-1], args.rounds, args.polls))
            if job:
                asyncio.run(cancel(server.url, tokens[-1], job))
    return 1 if n_errors else 0


if __name__ == "__main__":
    sys.exit(main())
