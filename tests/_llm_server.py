"""A local, scriptable OpenAI chat-completions server for tests (no network beyond 127.0.0.1).

Usage (any test module)::

    from _llm_server import FakeLLMServer, Reply

    @pytest.fixture
    def llm_server():
        with FakeLLMServer() as server:
            yield server

    def test_something(llm_server):
        llm_server.queue("ALL | Question", Reply(status=500), Reply(delay=2.0, content="late"))
        client = LLMClient(LLMConfig(llm_server.url, model="test", timeout=0.5))
        ...
        assert llm_server.requests[0].json["temperature"] == 1.0

Replies are served in queue order; when the queue is empty ``default`` decides: a string is
returned as the content, a callable gets the request JSON and returns a string or a ``Reply``.
Every request is recorded (path, headers, parsed JSON) in ``server.requests``.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass
class Reply:
    """One scripted response. ``content`` becomes choices[0].message.content of a well-formed
    completion; ``body`` (bytes or str) replaces the whole body verbatim (malformed bodies);
    ``status`` != 200 sends an error; ``delay`` seconds are slept first (to force timeouts)."""

    content: str | None = None
    status: int = 200
    body: bytes | str | None = None
    delay: float = 0.0
    headers: dict[str, str] = field(default_factory=dict)
    #: > 0: send the body one byte every ``drip`` seconds (a slow-drip endpoint: never trips a
    #: per-read timeout, only a whole-call deadline).
    drip: float = 0.0


@dataclass
class RecordedRequest:
    path: str
    headers: dict[str, str]
    json: Any
    raw: bytes

    @property
    def messages(self) -> list[dict[str, str]]:
        return list(self.json.get("messages", [])) if isinstance(self.json, dict) else []


Default = str | Callable[[Any], "str | Reply"] | Reply


def completion(content: str | None, model: str = "fake-model") -> dict[str, Any]:
    """A minimal well-formed chat-completions response body."""
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [{"index": 0, "finish_reason": "stop",
                     "message": {"role": "assistant", "content": content}}],
        "usage": {"prompt_tokens": 0, "completion_tokens": 0, "total_tokens": 0},
    }


class FakeLLMServer:
    """``http.server`` in a daemon thread on 127.0.0.1 with an ephemeral port."""

    def __init__(self, default: Default = "ALL | Question"):
        self.default: Default = default
        self.requests: list[RecordedRequest] = []
        self._queue: deque[Reply] = deque()
        self._lock = threading.Lock()
        self._closing = False
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True   # no 40 ms delayed-ACK stall per reply
            wbufsize = 1 << 16               # headers and body leave in one write

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
                return None

            def do_POST(self) -> None:  # noqa: N802
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length)
                try:
                    parsed = json.loads(raw)
                except ValueError:
                    parsed = None
                reply = server._next(parsed)
                with server._lock:
                    server.requests.append(RecordedRequest(
                        self.path, {k.lower(): v for k, v in self.headers.items()}, parsed, raw))
                if reply.delay:
                    time.sleep(reply.delay)
                if self.path.rstrip("/") != "/v1/chat/completions":
                    reply = Reply(status=404, body=json.dumps({"error": "not found"}))
                if reply.body is not None:
                    body = reply.body.encode() if isinstance(reply.body, str) else reply.body
                elif reply.status != 200:
                    body = json.dumps({"error": {"message": f"scripted {reply.status}"}}).encode()
                else:
                    body = json.dumps(completion(reply.content)).encode()
                try:
                    self.send_response(reply.status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(body)))
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    if reply.drip > 0:
                        self.wfile.flush()
                        for i in range(len(body)):
                            if server._closing:
                                return
                            self.wfile.write(body[i:i + 1])
                            self.wfile.flush()
                            time.sleep(reply.drip)
                    else:
                        self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):  # client gave up (timeout)
                    pass

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        kwargs={"poll_interval": 0.02}, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        """The base_url to configure a client with (``/chat/completions`` is appended)."""
        return f"http://127.0.0.1:{self.port}/v1"

    def queue(self, *replies: str | Reply) -> None:
        """Append replies (a string = a well-formed completion with that content)."""
        with self._lock:
            for r in replies:
                self._queue.append(Reply(content=r) if isinstance(r, str) else r)

    def _next(self, request_json: Any) -> Reply:
        with self._lock:
            if self._queue:
                return self._queue.popleft()
        d = self.default
        if isinstance(d, Reply):
            return d
        if callable(d):
            out = d(request_json)
            return Reply(content=out) if isinstance(out, str) else out
        return Reply(content=d)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._queue)

    def close(self) -> None:
        self._closing = True
        self._httpd.shutdown()
        self._httpd.server_close()

    def __enter__(self) -> FakeLLMServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
