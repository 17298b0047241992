"""The OpenAI-compatible client against a local chat-completions server."""

from __future__ import annotations

import json
import socket

import pytest
from _llm_server import FakeLLMServer, Reply

from hibridge.errors import ConfigError, ServiceError
from hibridge.llm import LLMClient, LLMConfig

KEY = "sk-secret-123456"


@pytest.fixture
def llm_server():
    with FakeLLMServer() as server:
        yield server


def make_client(server: FakeLLMServer, **kw) -> tuple[LLMClient, list[float]]:
    sleeps: list[float] = []
    opts = {"model": "test-model", "api_key": KEY, "timeout": 2.0, "max_retries": 2}
    opts.update(kw)
    return LLMClient(LLMConfig(server.url, **opts), sleep=sleeps.append), sleeps


MSGS = [{"role": "system", "content": "sys"}, {"role": "user", "content": "hello"}]


def test_success_posts_openai_request(llm_server):
    llm_server.queue("ALL | Question")
    client, sleeps = make_client(llm_server)
    assert client.chat(MSGS, temperature=1.0, top_p=1.0, max_tokens=40) == "ALL | Question"
    (req,) = llm_server.requests
    assert req.path == "/v1/chat/completions"
    assert req.json == {"model": "test-model", "messages": MSGS, "temperature": 1.0,
                        "top_p": 1.0, "max_tokens": 40}
    assert req.headers["authorization"] == f"Bearer {KEY}"
    assert sleeps == []


def test_retries_on_5xx_and_429_with_backoff(llm_server):
    llm_server.queue(Reply(status=500), Reply(status=429), "fine")
    client, sleeps = make_client(llm_server, backoff=0.5)
    assert client.chat(MSGS) == "fine"
    assert len(llm_server.requests) == 3
    assert sleeps == [0.5, 1.0]          # exponential backoff


def test_retry_after_header_is_honoured_and_capped(llm_server):
    llm_server.queue(Reply(status=429, headers={"Retry-After": "3"}),
                     Reply(status=503, headers={"Retry-After": "600"}), "ok")
    client, sleeps = make_client(llm_server, deadline=30.0)  # 13 s of waits: over the default
    assert client.chat(MSGS) == "ok"
    assert sleeps == [3.0, 10.0]


def test_persistent_500_raises_service_error(llm_server):
    llm_server.default = Reply(status=500)
    client, _ = make_client(llm_server, max_retries=1)
    with pytest.raises(ServiceError) as e:
        client.chat(MSGS)
    assert str(e.value) == (
        f"LLM endpoint {llm_server.url}/chat/completions (model 'test-model') answered HTTP 500 "
        '({"error": {"message": "scripted 500"}}) (2 attempts); check that the server is running '
        "and reachable, or raise HIBRIDGE_LLM_DEADLINE / HIBRIDGE_LLM_TIMEOUT / "
        "HIBRIDGE_LLM_MAX_RETRIES")
    assert len(llm_server.requests) == 2


def test_timeout_is_retried_then_succeeds(llm_server):
    llm_server.queue(Reply(content="late", delay=1.0), "quick")
    client, _ = make_client(llm_server, timeout=0.2, max_retries=1)
    assert client.chat(MSGS) == "quick"


def test_timeouts_exhaust_retries(llm_server):
    llm_server.default = Reply(content="late", delay=0.8)
    client, sleeps = make_client(llm_server, timeout=0.15, max_retries=1, backoff=0.25)
    with pytest.raises(ServiceError, match=r"timed out after 0.15 s \(2 attempts\)"):
        client.chat(MSGS)
    assert sleeps == [0.25]


def test_per_call_timeout_and_retries_override(llm_server):
    llm_server.default = Reply(content="late", delay=0.8)
    client, _ = make_client(llm_server, timeout=5.0, max_retries=3)
    with pytest.raises(ServiceError, match=r"timed out after 0.1 s \(1 attempt\)"):
        client.chat(MSGS, timeout=0.1, max_retries=0)


def test_client_error_is_not_retried_and_hides_the_key(llm_server):
    llm_server.queue(Reply(status=401, body=json.dumps({"error": f"bad key {KEY}"})))
    client, _ = make_client(llm_server)
    with pytest.raises(ServiceError) as e:
        client.chat(MSGS)
    msg = str(e.value)
    assert "HTTP 401" in msg and "HIBRIDGE_LLM_API_KEY" in msg
    assert KEY not in msg and "***" in msg
    assert len(llm_server.requests) == 1
    assert KEY not in repr(client) and KEY not in repr(client.config)


def test_404_hints_at_base_url(llm_server):
    client = LLMClient(LLMConfig(llm_server.url.removesuffix("/v1"), model="m"))
    with pytest.raises(ServiceError, match="usually ends in /v1"):
        client.chat(MSGS)


@pytest.mark.parametrize(("body", "expected"), [
    ("this is not json", "returned a body that is not JSON (this is not json)"),
    ('{"choices": []}', "returned JSON without choices[0].message.content"),
    ('{"choices": [{"message": {"content": null}}]}', "returned no text"),
    ('{"choices": [{"message": {"content": null, "refusal": "I can\'t help with\\nthat."}}]}',
     "refused to answer: \"I can't help with that.\""),
    ("[1, 2]", "returned JSON without choices[0].message.content"),
])
def test_malformed_bodies_raise_service_error(llm_server, body, expected):
    llm_server.queue(Reply(body=body))
    client, _ = make_client(llm_server)
    with pytest.raises(ServiceError, match=expected.replace("[", r"\[").replace("(", r"\(")
                       .replace(")", r"\)").replace("]", r"\]")):
        client.chat(MSGS)
    assert len(llm_server.requests) == 1     # malformed replies are not retried


def test_a_reply_larger_than_the_cap_is_refused(llm_server, monkeypatch):
    """A reply of exactly MAX_RESPONSE_BYTES is read; one byte more is an error (not
    retried), whatever its content."""
    from _llm_server import completion

    from hibridge import llm

    body = json.dumps(completion("ALL | Question"))
    llm_server.queue(Reply(body=body), Reply(body=body))
    client, sleeps = make_client(llm_server)
    monkeypatch.setattr(llm, "MAX_RESPONSE_BYTES", len(body))
    assert client.chat(MSGS) == "ALL | Question"
    monkeypatch.setattr(llm, "MAX_RESPONSE_BYTES", len(body) - 1)
    with pytest.raises(ServiceError) as e:
        client.chat(MSGS)
    assert str(e.value) == f"LLM endpoint {llm_server.url}/chat/completions sent more than " \
                           f"{len(body) - 1} bytes"
    assert len(llm_server.requests) == 2 and sleeps == []


def test_connection_refused_is_a_service_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sleeps: list[float] = []
    client = LLMClient(LLMConfig(f"http://127.0.0.1:{port}/v1", model="m", max_retries=1),
                       sleep=sleeps.append)
    with pytest.raises(ServiceError, match=r"could not connect .*\(2 attempts\); check that the "
                                           "server is running"):
        client.chat(MSGS)
    assert len(sleeps) == 1


def test_bad_messages_are_config_errors(llm_server):
    client, _ = make_client(llm_server)
    with pytest.raises(ConfigError, match="non-empty list"):
        client.chat([])
    with pytest.raises(ConfigError, match="unknown role 'robot'"):
        client.chat([{"role": "robot", "content": "x"}])
    assert llm_server.requests == []


# -- configuration ------------------------------------------------------------------------

def test_from_env_is_none_when_unconfigured():
    assert LLMConfig.from_env({}) is None
    assert LLMConfig.from_env({"HIBRIDGE_LLM_MODEL": "m"}) is None


def test_from_env_reads_every_variable():
    cfg = LLMConfig.from_env({
        "HIBRIDGE_LLM_BASE_URL": "http://h:1/v1/", "HIBRIDGE_LLM_API_KEY": KEY,
        "HIBRIDGE_LLM_MODEL": "gpt-4.1-mini", "HIBRIDGE_LLM_TIMEOUT": "7.5",
        "HIBRIDGE_LLM_MAX_RETRIES": "4"})
    assert cfg == LLMConfig("http://h:1/v1", api_key=KEY, model="gpt-4.1-mini", timeout=7.5,
                            max_retries=4)
    assert cfg.endpoint == "http://h:1/v1/chat/completions"
    assert KEY not in repr(cfg)


def test_config_validation_messages():
    with pytest.raises(ConfigError, match="must start with http:// or https://"):
        LLMConfig("localhost:8000", model="m")
    with pytest.raises(ConfigError, match="no LLM model name given .*HIBRIDGE_LLM_MODEL"):
        LLMConfig.from_env({"HIBRIDGE_LLM_BASE_URL": "http://h/v1"})
    with pytest.raises(ConfigError, match="positive number of seconds"):
        LLMConfig("http://h/v1", model="m", timeout=0)
    with pytest.raises(ConfigError, match="bad LLM setting in environment"):
        LLMConfig.from_env({"HIBRIDGE_LLM_BASE_URL": "http://h/v1", "HIBRIDGE_LLM_MODEL": "m",
                            "HIBRIDGE_LLM_TIMEOUT": "soon"})


def test_config_files_and_precedence(tmp_path):
    y = tmp_path / "llm.yaml"
    y.write_text("base_url: http://file/v1\nmodel: file-model\ntimeout: 3\n")
    j = tmp_path / "llm.json"
    j.write_text(json.dumps({"base_url": "http://json/v1", "model": "jm", "api_key": KEY}))
    assert LLMConfig.from_file(y) == LLMConfig("http://file/v1", model="file-model", timeout=3.0)
    assert LLMConfig.from_file(j).api_key == KEY
    env = {"HIBRIDGE_LLM_BASE_URL": "http://env/v1", "HIBRIDGE_LLM_MODEL": "env-model",
           "HIBRIDGE_LLM_TIMEOUT": "9"}
    merged = LLMConfig.resolve(y, env=env, model="cli-model", timeout=None)
    assert (merged.base_url, merged.model, merged.timeout) == ("http://file/v1", "cli-model", 3.0)
    assert LLMConfig.resolve(env={}) is None
    assert LLMConfig.resolve(env=env).model == "env-model"


def test_bad_config_files(tmp_path):
    with pytest.raises(ConfigError, match="LLM config file not found"):
        LLMConfig.from_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match=f"{bad}: the LLM config must be a mapping"):
        LLMConfig.from_file(bad)
    extra = tmp_path / "extra.json"
    extra.write_text('{"base_url": "http://h/v1", "model": "m", "temp": 1}')
    with pytest.raises(ConfigError, match=r"unknown LLM config key\(s\) \['temp'\]"):
        LLMConfig.from_file(extra)
    broken = tmp_path / "broken.json"
    broken.write_text("{nope")
    with pytest.raises(ConfigError, match=f"{broken}: not valid json"):
        LLMConfig.from_file(broken)
