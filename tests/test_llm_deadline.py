"""Issue 11: LLM waits are bounded. httpx's timeout is per read, so an endpoint that drips one
byte at a time never trips it; the client's one deadline per call (connect, every read,
retries, backoff) does, and its circuit breaker stops a live session from paying the wait on
every turn. Every bound here is measured."""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

import pytest
from _llm_server import FakeLLMServer, Reply

from hibridge.cli import main
from hibridge.errors import ServiceError
from hibridge.llm import LIVE_DEADLINE, LLMClient, LLMConfig

#: Cap the gate's and the model's epochs: these tests check the CLI, not the training.
_PARAMS = Path(__file__).with_name("_fast_params.yaml")
FAST = ["--params", str(_PARAMS)]

MSGS = [{"role": "user", "content": "hello"}]
LONG = "ALL | Question " * 40  # a ~600-byte body: minutes at one byte per 0.2 s


@pytest.fixture
def server():
    with FakeLLMServer() as s:
        yield s


def test_slow_drip_hits_the_deadline_not_the_read_timeout(server: FakeLLMServer) -> None:
    server.default = Reply(content=LONG, drip=0.2)
    client = LLMClient(LLMConfig(server.url, model="m", timeout=5.0, max_retries=2),
                       deadline=1.5)
    t0 = time.perf_counter()
    with pytest.raises(ServiceError, match="did not answer within the 1.5 s deadline"):
        client.chat(MSGS)
    took = time.perf_counter() - t0
    assert 1.4 <= took < 3.0, took
    assert client.n_requests == 1  # no retry after the deadline


def test_hanging_endpoint_with_retries_is_bounded(server: FakeLLMServer) -> None:
    server.default = Reply(content="late", delay=30.0)
    client = LLMClient(LLMConfig(server.url, model="m", timeout=20.0, max_retries=2,
                                 backoff=0.5), deadline=1.0)
    t0 = time.perf_counter()
    with pytest.raises(ServiceError, match="deadline"):
        client.chat(MSGS)
    assert time.perf_counter() - t0 < 2.5  # was 3 x 20 s + backoff = 62 s


def test_deadline_covers_backoff(server: FakeLLMServer) -> None:
    server.default = Reply(status=503)
    sleeps: list[float] = []
    client = LLMClient(LLMConfig(server.url, model="m", max_retries=5, backoff=2.0),
                       deadline=5.0, sleep=sleeps.append)
    with pytest.raises(ServiceError, match="no time for another attempt within the 5 s"):
        client.chat(MSGS)
    assert sleeps == [2.0]  # 2 s, then 4 s would cross the deadline: given up before it


def test_env_deadline_overrides_the_callers_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIBRIDGE_LLM_BASE_URL", "http://127.0.0.1:9/v1")
    monkeypatch.setenv("HIBRIDGE_LLM_MODEL", "m")
    assert LLMClient(LLMConfig.from_env()).deadline == 10.0
    assert LLMClient(LLMConfig.from_env(), deadline=LIVE_DEADLINE).deadline == 2.5
    monkeypatch.setenv("HIBRIDGE_LLM_DEADLINE", "4")
    assert LLMClient(LLMConfig.from_env(), deadline=LIVE_DEADLINE).deadline == 4.0


def test_circuit_breaker_skips_the_endpoint_then_tries_again(server: FakeLLMServer) -> None:
    now = [100.0]
    server.queue(Reply(content="late", delay=2.0))
    client = LLMClient(LLMConfig(server.url, model="m", timeout=0.3, max_retries=0,
                                 cooldown=30.0), clock=lambda: now[0] + time.monotonic())
    with pytest.raises(ServiceError, match="timed out"):
        client.chat(MSGS)
    assert not client.available
    t0 = time.perf_counter()
    with pytest.raises(ServiceError, match="is not called for 30 more s after a failure "
                                           r"\(timed out after 0.3 s\)"):
        client.chat(MSGS)
    assert time.perf_counter() - t0 < 1.0 and client.n_skipped == 1  # no request, no wait
    assert client.n_requests == 1
    now[0] += 31.0  # the cooldown has passed: the endpoint is tried again
    assert client.chat(MSGS) == "ALL | Question"
    assert client.n_requests == 2


def test_quick_http_errors_do_not_open_the_breaker(server: FakeLLMServer) -> None:
    server.queue(Reply(status=500))
    client = LLMClient(LLMConfig(server.url, model="m", max_retries=0))
    with pytest.raises(ServiceError, match="HTTP 500"):
        client.chat(MSGS)
    assert client.available and client.chat(MSGS) == "ALL | Question"


# -- the commands that were unbounded ------------------------------------------------------


@pytest.fixture(scope="module")
def bundle_with_surrogates(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("llmcli")
    data, bundle = d / "data.csv", d / "b"
    assert main(["simulate", "--conversations", "6", "--seed", "1", "--out", str(data)]) == 0
    assert main(["train", str(data), "--out", str(bundle), *FAST]) == 0
    assert main(["surrogates", str(bundle), str(data), "--no-plots", "--max-depth", "3"]) == 0
    return bundle, data


def _env(monkeypatch: pytest.MonkeyPatch, server: FakeLLMServer, **extra: str) -> None:
    monkeypatch.setenv("HIBRIDGE_LLM_BASE_URL", server.url)
    monkeypatch.setenv("HIBRIDGE_LLM_MODEL", "m")
    monkeypatch.setenv("HIBRIDGE_LLM_TIMEOUT", "5")
    monkeypatch.setenv("HIBRIDGE_LLM_MAX_RETRIES", "0")
    for k, v in extra.items():
        monkeypatch.setenv(k, v)


def test_explain_llm_narrator_falls_back_within_its_deadline(
        server: FakeLLMServer, bundle_with_surrogates: tuple[Path, Path],
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    bundle, data = bundle_with_surrogates
    server.default = Reply(content=LONG, drip=0.5)
    _env(monkeypatch, server, HIBRIDGE_LLM_DEADLINE="2")
    capsys.readouterr()
    t0 = time.perf_counter()
    rc = main(["explain", str(bundle), str(data), "--conversation", "mall-00000",
               "--after-turn", "3", "--narrator", "llm", "--format", "paper"])
    took = time.perf_counter() - t0
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert took < 10.0, took  # was still running at 240 s
    assert "did not answer within the 2 s deadline" in " ".join(cap.err.split())
    assert "How did the robot decide" in cap.out


def test_shell_llm_pays_the_wait_once(server: FakeLLMServer,
                                      bundle_with_surrogates: tuple[Path, Path],
                                      monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    bundle, _ = bundle_with_surrogates
    server.default = Reply(content=LONG, drip=0.5)
    _env(monkeypatch, server)
    lines = "".join(f"{who}: where is the pharmacy {i}?\n"
                    for i, who in enumerate(["left", "right"] * 3))
    monkeypatch.setattr(sys, "stdin", io.StringIO(lines))
    capsys.readouterr()
    t0 = time.perf_counter()
    rc = main(["shell", str(bundle), "--names", "left,right", "--perception", "llm", "--json"])
    took = time.perf_counter() - t0
    out = capsys.readouterr().out
    assert rc == 0
    decisions = [json.loads(x) for x in out.splitlines() if x.strip()]
    assert len(decisions) == 6
    # one live deadline (2.5 s) for the first turn, then the breaker: no more waits
    assert took < LIVE_DEADLINE + 6.0, took
    assert len(server.requests) == 1


def test_shell_announces_the_fallback_once(server: FakeLLMServer,
                                           bundle_with_surrogates: tuple[Path, Path],
                                           monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bundle, _ = bundle_with_surrogates
    server.default = Reply(content="late", delay=30.0)  # a hanging endpoint
    _env(monkeypatch, server, HIBRIDGE_LLM_DEADLINE="1")
    monkeypatch.setattr(sys, "stdin", io.StringIO("left: hello\nright: hi\nleft: where?\n"))
    capsys.readouterr()
    t0 = time.perf_counter()
    assert main(["shell", str(bundle), "--names", "left,right", "--perception", "llm"]) == 0
    assert time.perf_counter() - t0 < 10.0
    out = " ".join(capsys.readouterr().out.split())
    assert out.count("LLM perception failed") == 1  # the full reason, once
    assert out.count("perception: LLM unavailable, fallback used") == 2


def test_compressed_replies_are_decoded_once(server: FakeLLMServer) -> None:
    """The body is read raw in chunks (for the deadline) and decoded once afterwards."""
    import gzip

    from _llm_server import completion

    body = gzip.compress(json.dumps(completion("ALL | Answer")).encode())
    server.queue(Reply(body=body, headers={"Content-Encoding": "gzip"}))
    client = LLMClient(LLMConfig(server.url, model="m"))
    assert client.chat(MSGS) == "ALL | Answer"
