"""Schemathesis fuzzes every operation of the OpenAPI schema against a live server on loopback.

The server has tokens (two clients) and no workers, so submitted sweeps stay queued and no solve
starts. Each operation gets a bounded number of generated requests, valid and invalid; every answer
must be documented (status, content type, headers, body schema), never a 5xx, invalid input must be
refused, and the token must be enforced. Not checked: that every schema-valid request is accepted
(``positive_data_acceptance``): rules across values (a monotonic knee phase for every combination, at
most 48 settings in the product, one trajectory when mirrored) cannot be said in JSON Schema and are
answered 422 naming the field.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402
from hypothesis.configuration import set_hypothesis_home_dir  # noqa: E402

from api.access import token_hash  # noqa: E402
from api.testing import running_server  # noqa: E402

TOKEN = "fuzz-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
EXAMPLES = int(os.environ.get("KAFO_FUZZ_EXAMPLES", "30"))
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "kafo-hypothesis")  # not .hypothesis/ in the working tree


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    (tmp / "tokens").write_text(f"fuzz:{token_hash(TOKEN)}\nother:{token_hash('x' * 32)}\n")
    env = {"KAFO_DATABASE_URL": f"sqlite:///{tmp / 'jobs.db'}", "KAFO_CACHE_DIR": str(tmp / "cache"),
           "KAFO_WORKERS": "0", "KAFO_API_TOKEN_FILE": str(tmp / "tokens"), "KAFO_MAX_ACTIVE_JOBS": "3"}
    with running_server(env, log=tmp / "serve.log") as server:
        yield server


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(f"{fuzz_server.url}/openapi.json")


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
          database=None)
def test_every_operation_conforms_and_never_fails(case):
    case.call_and_validate(headers=AUTH, timeout=30,
                           excluded_checks=[schemathesis.checks.positive_data_acceptance])
