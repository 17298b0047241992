"""The one OpenAI-compatible chat client of the project (LLM baseline, LLM narrator, runtime).

LLM backends are optional: nothing in hibridge needs a network by default. A user configures an
endpoint with explicit arguments, environment variables or a YAML/JSON file; every feature that
uses an LLM has an offline default when none is configured (``LLMConfig.from_env()`` is None).

Configuration (later sources override earlier ones in ``LLMConfig.resolve``):

- environment: ``HIBRIDGE_LLM_BASE_URL``, ``HIBRIDGE_LLM_API_KEY``, ``HIBRIDGE_LLM_MODEL``,
  ``HIBRIDGE_LLM_TIMEOUT``, ``HIBRIDGE_LLM_MAX_RETRIES``, ``HIBRIDGE_LLM_DEADLINE``,
  ``HIBRIDGE_LLM_COOLDOWN``;
- a file (YAML or JSON) with keys ``base_url``, ``api_key``, ``model``, ``timeout``,
  ``max_retries``, ``deadline``, ``cooldown``;
- explicit arguments.

``base_url`` is the API root that ``/chat/completions`` is appended to, e.g.
``https://api.openai.com/v1`` or ``http://localhost:8000/v1`` (vLLM, llama.cpp, Ollama...).
The API key is never logged, never shown in ``repr`` and never put into an error message.

**Bounded waits.** ``timeout`` is per HTTP read (httpx's meaning), which an endpoint that
sends one byte per second never trips. So every ``chat`` call also has ONE deadline covering
connect, every read, all retries and the backoff between them: ``deadline`` seconds
(``HIBRIDGE_LLM_DEADLINE``; when unset, the caller's choice: ``OFFLINE_DEADLINE`` = 10 s for
offline jobs, ``LIVE_DEADLINE`` = 2.5 s on the live robot's path). The request runs in a worker
thread that checks the deadline between chunks, and the caller waits no longer than the
deadline. **Circuit breaker**: after a call fails in a way that cost waiting time (its last
attempt timed out, hit the deadline or could not connect), the client refuses further calls
at once for ``cooldown`` seconds (``HIBRIDGE_LLM_COOLDOWN``, default 30 s), so a live
session does not pay the wait on every turn; callers fall back exactly as for any other
``ServiceError``.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import httpx

from hibridge._http import Late, read_capped
from hibridge.errors import ConfigError, ServiceError

ENV_BASE_URL = "HIBRIDGE_LLM_BASE_URL"
ENV_API_KEY = "HIBRIDGE_LLM_API_KEY"
ENV_MODEL = "HIBRIDGE_LLM_MODEL"
ENV_TIMEOUT = "HIBRIDGE_LLM_TIMEOUT"
ENV_MAX_RETRIES = "HIBRIDGE_LLM_MAX_RETRIES"
ENV_DEADLINE = "HIBRIDGE_LLM_DEADLINE"
ENV_COOLDOWN = "HIBRIDGE_LLM_COOLDOWN"

#: Default whole-call deadline of offline paths (LLM baseline, narrator), seconds.
OFFLINE_DEADLINE = 10.0
#: Default whole-call deadline on the live robot's path (shell, serve), seconds.
LIVE_DEADLINE = 2.5
#: Seconds the client stops calling an endpoint after a failure.
DEFAULT_COOLDOWN = 30.0
#: Largest response body read (a chat completion is a few kB).
MAX_RESPONSE_BYTES = 8 << 20

_CONFIG_KEYS = ("base_url", "api_key", "model", "timeout", "max_retries", "deadline",
                "cooldown")
#: Longest wait between retries, whatever the server's Retry-After says.
MAX_BACKOFF = 10.0

Message = Mapping[str, str]


@runtime_checkable
class ChatBackend(Protocol):
    """Anything that answers chat messages; ``LLMClient`` is the real one, tests may pass fakes."""

    def chat(self, messages: Sequence[Message], temperature: float = 1.0, top_p: float = 1.0,
             max_tokens: int = 40) -> str: ...


@dataclass(frozen=True)
class LLMConfig:
    """Where and how to reach an OpenAI-compatible chat-completions endpoint.

    ``timeout`` is seconds per HTTP attempt; ``max_retries`` extra attempts after a 429, a 5xx,
    a timeout or a connection failure (with exponential backoff starting at ``backoff`` s)."""

    base_url: str
    api_key: str | None = field(default=None, repr=False)
    model: str = ""
    timeout: float = 20.0
    max_retries: int = 2
    backoff: float = 0.5
    #: Whole-call deadline in seconds; None = the client's (caller's) default.
    deadline: float | None = None
    cooldown: float = DEFAULT_COOLDOWN

    def __post_init__(self) -> None:
        url = str(self.base_url).strip()
        if not url.startswith(("http://", "https://")):
            raise ConfigError(
                f"LLM base_url {url!r} must start with http:// or https:// "
                f"(e.g. https://api.openai.com/v1); set it with {ENV_BASE_URL} or a config file")
        object.__setattr__(self, "base_url", url.rstrip("/"))
        if not str(self.model).strip():
            raise ConfigError(
                f"no LLM model name given for {self.base_url}; set {ENV_MODEL} or 'model' "
                "in the LLM config file (e.g. gpt-4.1-mini)")
        if not (isinstance(self.timeout, int | float) and math.isfinite(self.timeout)
                and self.timeout > 0):
            raise ConfigError(f"LLM timeout must be a positive number of seconds, "
                              f"got {self.timeout!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ConfigError(f"LLM max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.deadline is not None and not (
                isinstance(self.deadline, int | float) and math.isfinite(self.deadline)
                and self.deadline > 0):
            raise ConfigError(f"LLM deadline must be a positive number of seconds, "
                              f"got {self.deadline!r}")
        if not (isinstance(self.cooldown, int | float) and math.isfinite(self.cooldown)
                and self.cooldown >= 0):
            raise ConfigError(f"LLM cooldown must be a number of seconds >= 0, "
                              f"got {self.cooldown!r}")
        if self.backoff < 0:
            raise ConfigError(f"LLM backoff must be >= 0, got {self.backoff!r}")
        if self.api_key is not None and not str(self.api_key).strip():
            object.__setattr__(self, "api_key", None)

    @property
    def endpoint(self) -> str:
        return f"{self.base_url}/chat/completions"

    def with_options(self, **changes: Any) -> LLMConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    # -- sources ------------------------------------------------------------------------

    @staticmethod
    def _env_values(env: Mapping[str, str] | None = None) -> dict[str, Any]:
        env = os.environ if env is None else env
        out: dict[str, Any] = {}
        names = {"base_url": ENV_BASE_URL, "api_key": ENV_API_KEY, "model": ENV_MODEL,
                 "timeout": ENV_TIMEOUT, "max_retries": ENV_MAX_RETRIES,
                 "deadline": ENV_DEADLINE, "cooldown": ENV_COOLDOWN}
        for key, var in names.items():
            value = env.get(var)
            if value is not None and value.strip():
                out[key] = value.strip()
        return _coerce(out, source="environment")

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> LLMConfig | None:
        """The endpoint configured by environment variables, or None when
        ``HIBRIDGE_LLM_BASE_URL`` is not set (the offline default)."""
        values = cls._env_values(env)
        if "base_url" not in values:
            return None
        return cls(**values)

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> LLMConfig:
        """Read a YAML or JSON file with keys base_url, api_key, model, timeout, max_retries."""
        return cls(**_read_file(Path(path)))

    @classmethod
    def resolve(cls, path: str | os.PathLike[str] | None = None, *,
                env: Mapping[str, str] | None = None, **explicit: Any) -> LLMConfig | None:
        """Merge environment < file < explicit arguments (None values ignored); None when no
        source gives a base_url, so callers can fall back to their offline default."""
        unknown = set(explicit) - set(_CONFIG_KEYS) - {"backoff"}
        if unknown:
            raise ConfigError(f"unknown LLM option(s) {sorted(unknown)}; "
                              f"expected {list(_CONFIG_KEYS)}")
        values = cls._env_values(env)
        if path is not None:
            values.update(_read_file(Path(path)))
        values.update({k: v for k, v in explicit.items() if v is not None})
        if "base_url" not in values:
            return None
        return cls(**values)


def _coerce(values: dict[str, Any], source: str) -> dict[str, Any]:
    out = dict(values)
    try:
        for key in ("timeout", "deadline", "cooldown"):
            if key in out:
                out[key] = float(out[key])
        if "max_retries" in out:
            out["max_retries"] = int(out["max_retries"])
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad LLM setting in {source}: {e}") from None
    for key in ("base_url", "api_key", "model"):
        if key in out and out[key] is not None:
            out[key] = str(out[key])
    return out


def _read_file(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: LLM config file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read LLM config file ({e})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml
            data = yaml.safe_load(text)
    except (json.JSONDecodeError, ValueError) as e:
        raise ConfigError(f"{path}: not valid {path.suffix.lstrip('.') or 'YAML'} ({e})") from None
    except Exception as e:  # yaml.YAMLError and friends
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the LLM config must be a mapping with keys "
                          f"{', '.join(_CONFIG_KEYS)}")
    unknown = set(data) - set(_CONFIG_KEYS) - {"backoff"}
    if unknown:
        raise ConfigError(f"{path}: unknown LLM config key(s) {sorted(unknown)}; "
                          f"expected {', '.join(_CONFIG_KEYS)}")
    return _coerce({k: v for k, v in data.items() if v is not None}, source=str(path))


class LLMClient:
    """Synchronous chat-completions client with timeouts, one deadline per call, retries, a
    circuit breaker and clear errors.

    ``deadline`` is the whole-call deadline used when the configuration gives none (callers
    choose: ``OFFLINE_DEADLINE`` or ``LIVE_DEADLINE``).

    >>> client = LLMClient(LLMConfig("http://localhost:8000/v1", model="m"))  # doctest: +SKIP
    >>> client.chat([{"role": "user", "content": "hi"}])                      # doctest: +SKIP
    """

    def __init__(self, config: LLMConfig, *, transport: httpx.BaseTransport | None = None,
                 sleep: Callable[[float], None] = time.sleep,
                 deadline: float = OFFLINE_DEADLINE,
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._sleep = sleep
        self._clock = clock
        self.deadline = float(config.deadline if config.deadline is not None else deadline)
        if not (math.isfinite(self.deadline) and self.deadline > 0):
            raise ConfigError(f"LLM deadline must be > 0 seconds, got {deadline!r}")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if config.api_key:
            headers["Authorization"] = f"Bearer {config.api_key}"
        self._http = httpx.Client(headers=headers, transport=transport,
                                  timeout=httpx.Timeout(config.timeout))
        #: HTTP attempts made (successful or not), for reports and tests.
        self.n_requests = 0
        #: Calls refused at once because the circuit breaker was open.
        self.n_skipped = 0
        self._open_until = -math.inf
        self._open_reason = ""

    def __repr__(self) -> str:
        return f"LLMClient(model={self.config.model!r}, base_url={self.config.base_url!r})"

    def __enter__(self) -> LLMClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    @classmethod
    def from_env(cls, deadline: float = OFFLINE_DEADLINE) -> LLMClient | None:
        """A client for the endpoint in the environment, or None when none is configured."""
        config = LLMConfig.from_env()
        return None if config is None else cls(config, deadline=deadline)

    @property
    def available(self) -> bool:
        """False while the circuit breaker is open (the endpoint failed recently)."""
        return self._clock() >= self._open_until

    def reset(self) -> None:
        """Close the circuit breaker: the next call tries the endpoint again."""
        self._open_until = -math.inf

    def _trip(self, reason: str) -> None:
        if self.config.cooldown > 0:
            self._open_until = self._clock() + self.config.cooldown
            self._open_reason = reason

    def chat(self, messages: Sequence[Message], temperature: float = 1.0, top_p: float = 1.0,
             max_tokens: int = 40, *, timeout: float | None = None,
             max_retries: int | None = None, deadline: float | None = None) -> str:
        """Send ``messages`` and return the first choice's text.

        Retries 429 / 5xx / timeouts / connection errors ``max_retries`` times with exponential
        backoff (honouring a numeric Retry-After, capped at 10 s), all within ONE deadline
        (``deadline`` s, default the client's), then raises ServiceError and opens the circuit
        breaker for ``config.cooldown`` s (calls in that time raise ServiceError at once).
        Other HTTP errors and malformed responses raise ServiceError at once."""
        payload = {
            "model": self.config.model,
            "messages": _check_messages(messages),
            "temperature": float(temperature),
            "top_p": float(top_p),
            "max_tokens": int(max_tokens),
        }
        where = f"LLM endpoint {self.config.endpoint} (model {self.config.model!r})"
        now = self._clock()
        if now < self._open_until:
            self.n_skipped += 1
            raise ServiceError(
                f"{where} is not called for {self._open_until - now:.0f} more s after a "
                f"failure ({self._open_reason})")
        retries = self.config.max_retries if max_retries is None else int(max_retries)
        per_try = self.config.timeout if timeout is None else float(timeout)
        budget = self.deadline if deadline is None else float(deadline)
        t_end = now + budget
        extra = 0.0  # sleeps that took less real time than asked (an injected fake sleep)

        def remaining() -> float:
            return t_end - self._clock() - extra

        last_problem = ""
        last_retry_after: float | None = None
        tries = 0
        slow = False  # a failure that cost waiting time (timeout, deadline, no connection)
        for attempt in range(retries + 1):
            if attempt:
                delay = min(MAX_BACKOFF, self._delay(attempt, last_retry_after))
                if delay >= remaining():
                    last_problem += (f"; no time for another attempt within the {budget:g} s "
                                     "deadline")
                    break
                s0 = self._clock()
                self._sleep(delay)
                extra += max(0.0, delay - (self._clock() - s0))
            last_retry_after = None
            left = remaining()
            if left <= 0:
                last_problem = f"did not answer within the {budget:g} s deadline"
                slow = True
                break
            self.n_requests += 1
            tries += 1
            try:
                status, body, headers = self._post(payload, min(per_try, left), t_end - extra)
            except Late:
                last_problem = f"did not answer within the {budget:g} s deadline"
                slow = True
                break
            except httpx.TimeoutException:
                last_problem = f"timed out after {min(per_try, left):g} s"
                slow = True
                continue
            except httpx.TransportError as e:
                last_problem = f"could not connect ({type(e).__name__}: {self._redact(str(e))})"
                slow = True
                continue
            response = httpx.Response(status, headers=headers, content=body)
            if status == 429 or status >= 500:
                last_problem = f"answered HTTP {status}{self._snippet(response)}"
                last_retry_after = _retry_after(response)
                slow = False
                continue
            if status >= 400:
                raise ServiceError(f"{where} answered HTTP {status}{self._snippet(response)}; "
                                   f"{_hint(status)}")
            return self._content(response, where)
        if slow:  # a quick HTTP error costs nothing to try again; a hanging endpoint does
            self._trip(last_problem.split(";")[0])
        raise ServiceError(
            f"{where} {last_problem} ({tries} attempt{'s' if tries != 1 else ''}); check that "
            f"the server is running and reachable, or raise {ENV_DEADLINE} / {ENV_TIMEOUT} / "
            f"{ENV_MAX_RETRIES}")

    def _post(self, payload: dict[str, Any], per_try: float, t_end: float
              ) -> tuple[int, bytes, httpx.Headers]:
        """One attempt, run in a worker thread so that the caller never waits past ``t_end``;
        the worker itself stops between chunks once ``t_end`` has passed."""
        result: dict[str, Any] = {}
        done = threading.Event()

        def work() -> None:
            try:
                request = self._http.build_request("POST", self.config.endpoint, json=payload,
                                                   timeout=httpx.Timeout(per_try))
                response = self._http.send(request, stream=True)
                try:
                    body = read_capped(response.iter_raw(),  # decoded once, by _content
                                       limit=MAX_RESPONSE_BYTES + 1, t_end=t_end,
                                       clock=self._clock)
                    if len(body) > MAX_RESPONSE_BYTES:
                        raise ServiceError(f"LLM endpoint {self.config.endpoint} sent more "
                                           f"than {MAX_RESPONSE_BYTES} bytes")
                    result["ok"] = (response.status_code, body, response.headers)
                finally:
                    response.close()
            except BaseException as e:  # handed to the caller
                result["error"] = e
            finally:
                done.set()

        worker = threading.Thread(target=work, name="hibridge-llm", daemon=True)
        worker.start()
        if not done.wait(max(0.0, t_end - self._clock())):
            raise Late()
        if "error" in result:
            raise result["error"]
        return result["ok"]

    # -- helpers ------------------------------------------------------------------------

    def _delay(self, attempt: int, retry_after: float | None) -> float:
        if retry_after is not None:
            return retry_after
        return self.config.backoff * (2 ** (attempt - 1))

    def _redact(self, text: str) -> str:
        key = self.config.api_key
        return text.replace(key, "***") if key else text

    def _snippet(self, response: httpx.Response) -> str:
        body = " ".join(response.text.split())[:200]
        return f" ({self._redact(body)})" if body else ""

    def _content(self, response: httpx.Response, where: str) -> str:
        try:
            data = response.json()
        except (json.JSONDecodeError, UnicodeDecodeError, ValueError):
            raise ServiceError(
                f"{where} returned a body that is not JSON{self._snippet(response)}; check that "
                "base_url points at an OpenAI-compatible API (it usually ends in /v1)") from None
        try:
            content = data["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise ServiceError(
                f"{where} returned JSON without choices[0].message.content"
                f"{self._snippet(response)}; check that the server speaks the OpenAI "
                "chat-completions API") from None
        refusal = data["choices"][0]["message"].get("refusal")
        if content is None and isinstance(refusal, str) and refusal.strip():
            # OpenAI's structured refusal: content is null, the reason is in "refusal"
            raise ServiceError(f"{where} refused to answer: "
                               f"{self._redact(' '.join(refusal.split())[:200])!r}")
        if not isinstance(content, str):
            raise ServiceError(f"{where} returned no text in choices[0].message.content "
                               f"(got {type(content).__name__})")
        return content


def _check_messages(messages: Sequence[Message]) -> list[dict[str, str]]:
    out: list[dict[str, str]] = []
    if isinstance(messages, str | bytes) or not messages:
        raise ConfigError("chat messages must be a non-empty list of {role, content} mappings")
    for i, m in enumerate(messages):
        try:
            role, content = m["role"], m["content"]
        except (KeyError, TypeError):
            raise ConfigError(f"chat message {i} needs 'role' and 'content'") from None
        if role not in ("system", "user", "assistant"):
            raise ConfigError(f"chat message {i} has unknown role {role!r}")
        if not isinstance(content, str):
            raise ConfigError(f"chat message {i} content must be text")
        out.append({"role": role, "content": content})
    return out


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    if value is None:
        return None
    try:
        seconds = float(value)
    except ValueError:
        return None
    return max(0.0, seconds) if math.isfinite(seconds) else None


def _hint(status: int) -> str:
    if status in (401, 403):
        return f"check the API key ({ENV_API_KEY} or 'api_key' in the LLM config file)"
    if status == 404:
        return (f"check base_url ({ENV_BASE_URL}; the client appends /chat/completions, so it "
                f"usually ends in /v1) and the model name ({ENV_MODEL})")
    return "check the request settings (model name, max_tokens) against the server's docs"
