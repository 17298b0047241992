"""Schemathesis over the service's full OpenAPI schema (bounded, derandomised examples, valid
and invalid bodies): no generated request makes a 5xx, and the live session the bodies hit
stays readable."""

from __future__ import annotations

from typing import Any

import pytest
from _helpers_runtime import trained_bundle, with_threshold
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

from hibridge.runtime.server import create_app

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is not installed "
                                   "(pip install -e '.[test]')")
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402

# schemathesis needs the schema at collection time, so the app is built on import (a small
# bundle trained once, a few seconds)
_bundle = trained_bundle(str(Path(tempfile.gettempdir()) / "hibridge-fuzz-bundles"))
APP = create_app(with_threshold(_bundle, 0.0), names=["left", "right"],
                 max_sessions=50)
CLIENT = TestClient(APP)
SID = CLIENT.post("/sessions").json()["id"]
pytestmark = pytest.mark.slow  # about 20 s of calls on 2 cores
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
schema.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
                                deterministic=True)


@schema.parametrize()
@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
def test_no_input_makes_a_server_error(case: Any) -> None:
    if "sid" in (case.path_parameters or {}) and len(repr(case.body)) % 4:
        case.path_parameters["sid"] = SID  # most bodies go to a live session
    case.call_and_validate(checks=[not_a_server_error])
    r = CLIENT.get(f"/sessions/{SID}")
    assert r.status_code in (200, 404), r.text  # 404 only when the cap evicted it
