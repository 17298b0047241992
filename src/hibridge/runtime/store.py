"""Durable sessions for ``hibridge serve``: every acknowledged turn and decision, in SQL.

One database (SQLAlchemy URL) holds these tables:

- ``hibridge_sessions``: id, owning client, creation and last-use time (seconds since the
  epoch), a version counter (one per acknowledged write), the session's configuration
  (participants given up front, scenario) and the state the turns do not determine (JSON:
  the turn taker's open turn and floor window, the template generator's rotation);
- ``hibridge_turns``: the transcript, one row per turn (human and robot), as the canonical table;
- ``hibridge_decisions``: every decision, as the JSON the service returned;
- ``hibridge_messages``: per acknowledged step (by the version it made), the messages its
  WebSocket subscribers got, so that every replica forwards them to its own sockets (the
  last ``KEEP_MESSAGES`` steps of each session);
- ``hibridge_gone``: why the last ``KEEP_GONE`` sessions that were evicted or expired are gone
  (id, ``expired``/``quota``/``cap``, when), written in the transaction that deletes them, so
  every replica, and a restarted server, tells a request for one why rather than "no session".
  ``create_all`` adds it to a database made by an earlier version.

A live session is rebuilt by replaying its stored turns through a fresh ``Session`` (the
features are a function of the turns, so they equal the ones before a restart). Writes are
optimistic: ``append`` commits only if the version is still the one the caller read, so two
replicas sharing one PostgreSQL database never interleave half-turns; the loser re-reads and
retries. SQLite (the default, one host) runs in WAL mode; with ``synchronous="normal"`` (the
default) a commit is in the WAL file before the reply, so it survives the process being killed
(SIGKILL, a crash) but a power cut may lose the last few; ``"full"`` also fsyncs every commit
(a few ms each), as PostgreSQL does by default.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import (
    Column,
    Double,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    bindparam,
    create_engine,
    delete,
    event,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import ArgumentError, NoSuchModuleError, SQLAlchemyError

from hibridge._urls import db_error, redact
from hibridge.data.schema import Turn
from hibridge.errors import ConfigError

DEFAULT_DB_NAME = "hibridge-sessions.sqlite"

_metadata = MetaData()
sessions_table = Table(
    "hibridge_sessions", _metadata,
    Column("id", String(32), primary_key=True),
    Column("client", String(128), nullable=False, index=True),
    Column("created", Double, nullable=False),
    Column("last_used", Double, nullable=False, index=True),
    Column("version", Integer, nullable=False),
    Column("config", Text, nullable=False),
    Column("turn_taking", Text, nullable=False),
)
turns_table = Table(
    "hibridge_turns", _metadata,
    Column("session_id", String(32), primary_key=True),
    Column("idx", Integer, primary_key=True, autoincrement=False),
    Column("speaker", Text, nullable=False),
    Column("addressee", Text, nullable=True),
    Column("dialogue_act", Text, nullable=False),
    Column("start", Double, nullable=False),
    Column("end", Double, nullable=False),
    Column("text", Text, nullable=False),
)
decisions_table = Table(
    "hibridge_decisions", _metadata,
    Column("session_id", String(32), primary_key=True),
    Column("seq", Integer, primary_key=True, autoincrement=False),
    Column("data", Text, nullable=False),
)
messages_table = Table(
    "hibridge_messages", _metadata,
    Column("session_id", String(32), primary_key=True),
    Column("version", Integer, primary_key=True, autoincrement=False),
    Column("data", Text, nullable=False),
)
gone_table = Table(
    "hibridge_gone", _metadata,
    Column("id", String(32), primary_key=True),
    Column("why", String(16), nullable=False),
    Column("at", Double, nullable=False, index=True),
)
#: Steps whose socket messages are kept per session (enough for any replica's poll to catch
#: up; older ones are pruned as new ones come).
KEEP_MESSAGES = 200
#: Closed sessions whose reason is kept (the most recent; older ones are pruned on write).
KEEP_GONE = 4096


class StoreError(ConfigError):
    """The session database cannot be opened or used."""


@dataclass
class StoredSession:
    """One session as stored (the input of a rebuild)."""

    id: str
    client: str
    created: float
    last_used: float
    version: int
    config: dict[str, Any]
    turn_taking: dict[str, Any]
    turns: list[Turn] = field(default_factory=list)
    decisions: list[dict[str, Any]] = field(default_factory=list)


def database_url(db: str | None, bundle_dir: str | Path | None = None) -> str:
    """The SQLAlchemy URL for ``--db``: a URL as is, a file path as SQLite, and by default
    ``hibridge-sessions.sqlite`` beside the bundle when that directory is writable, else in
    the working directory."""
    if db and "://" in db:
        return _driver(db)
    if db:
        path = Path(db).expanduser()
    else:
        path = Path(DEFAULT_DB_NAME)
        if bundle_dir is not None:
            beside = Path(bundle_dir).resolve().parent
            if _writable(beside):
                path = beside / DEFAULT_DB_NAME
    if not path.parent.is_dir():
        raise StoreError(f"--db {path}: directory {path.parent} does not exist")
    return f"sqlite:///{path.resolve()}"


def _driver(url: str) -> str:
    """``postgresql://`` means psycopg2 to SQLAlchemy; use psycopg (3) when only it is here."""
    import importlib.util

    if url.startswith(("postgresql://", "postgres://")) and \
            importlib.util.find_spec("psycopg2") is None and \
            importlib.util.find_spec("psycopg") is not None:
        return "postgresql+psycopg://" + url.split("://", 1)[1]
    return url


def _writable(directory: Path) -> bool:
    import os

    return directory.is_dir() and os.access(directory, os.W_OK)


def _dumps(value: Any) -> str:
    return json.dumps(value, ensure_ascii=True, allow_nan=False, separators=(",", ":"))


class SessionDB:
    """The session tables in one database (see the module docstring). Thread-safe: each call
    uses its own connection from the engine's pool."""

    def __init__(self, url: str, sqlite_sync: str = "normal"):
        if sqlite_sync.lower() not in ("normal", "full"):
            raise StoreError(f"SQLite sync mode {sqlite_sync!r}: choose normal or full")
        self.url = url
        self.sqlite_sync = sqlite_sync.upper()
        self.dialect = url.split(":", 1)[0].split("+", 1)[0]
        # SQLite has one writer at a time anyway: queue in-process rather than on its lock
        self._lock: Any = threading.Lock() if self.dialect == "sqlite" else nullcontext()
        try:
            if self.dialect == "sqlite":
                self.engine = self._sqlite(url, self.sqlite_sync)
            else:
                self.engine = create_engine(url, pool_pre_ping=True, pool_size=8,
                                            max_overflow=16)
            _metadata.create_all(self.engine)
        except (ArgumentError, NoSuchModuleError) as e:
            raise StoreError(f"--db {redact(url)}: not a database URL SQLAlchemy can open "
                             f"({e.__class__.__name__}); use a file path (SQLite) or "
                             f"postgresql://user:pass@host/db") from None
        except ModuleNotFoundError as e:
            raise StoreError(f"--db {redact(url)}: the database driver is not installed "
                             f"({e.name}); for PostgreSQL: pip install 'psycopg[binary]'"
                             ) from None
        except SQLAlchemyError as e:
            raise StoreError(f"cannot open the session database {redact(url)}: "
                             f"{_short(e)}") from None

    @staticmethod
    def _sqlite(url: str, sync: str) -> Engine:
        from sqlalchemy.pool import StaticPool

        memory = url in ("sqlite://", "sqlite:///:memory:")
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False},
                               **({"poolclass": StaticPool} if memory else {}))

        @event.listens_for(engine, "connect")
        def _connect(dbapi_conn: Any, _record: Any) -> None:
            dbapi_conn.isolation_level = None  # SQLAlchemy emits BEGIN itself (below)
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA synchronous={sync}")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        @event.listens_for(engine, "begin")
        def _begin(conn: Any) -> None:
            conn.exec_driver_sql("BEGIN IMMEDIATE")  # writers queue instead of deadlocking

        return engine

    @contextmanager
    def _tx(self) -> Iterator[Any]:
        with self._lock, self.engine.begin() as conn:
            yield conn

    @contextmanager
    def _read(self) -> Iterator[Any]:
        with self._lock, self.engine.connect() as conn:
            yield conn

    def describe(self) -> str:
        """The database without credentials (for /health and messages)."""
        return redact(self.url)

    def close(self) -> None:
        self.engine.dispose()

    # -- sessions -------------------------------------------------------------------------

    def create(self, sid: str, client: str, now: float, config: dict[str, Any],
               turn_taking: dict[str, Any], *, cap: int, per_client: int,
               ttl: float) -> list[tuple[str, str]]:
        """Insert a new session; first drop expired ones, then make room: a client at its
        quota loses its own least recently used session; when the database is full, the
        least recently used session of the client holding the most sessions goes (so one
        client never pushes another below its share). Returns the dropped sessions as
        (id, why): why is ``expired``, ``quota`` or ``cap``; they are deleted with their
        turns, decisions and messages, and their ``why`` is kept (:meth:`gone`)."""
        evicted: list[tuple[str, str]] = []
        s = sessions_table
        with self._tx() as conn:
            expired = [r[0] for r in conn.execute(
                select(s.c.id).where(s.c.last_used < now - ttl))]
            evicted += [(sid, "expired") for sid in expired]
            self._delete(conn, expired)
            own = conn.execute(select(func.count()).select_from(s).where(
                s.c.client == client)).scalar_one()
            while own >= per_client:
                victim = conn.execute(select(s.c.id).where(s.c.client == client)
                                      .order_by(s.c.last_used).limit(1)).scalar_one()
                self._delete(conn, [victim])
                evicted.append((victim, "quota"))
                own -= 1
            total = conn.execute(select(func.count()).select_from(s)).scalar_one()
            while total >= cap:
                heavy = conn.execute(select(s.c.client).group_by(s.c.client)
                                     .order_by(func.count().desc(), func.min(s.c.last_used))
                                     .limit(1)).scalar_one()
                victim = conn.execute(select(s.c.id).where(s.c.client == heavy)
                                      .order_by(s.c.last_used).limit(1)).scalar_one()
                self._delete(conn, [victim])
                evicted.append((victim, "cap"))
                total -= 1
            self._bury(conn, evicted, now)
            conn.execute(insert(s).values(id=sid, client=client, created=now, last_used=now,
                                          version=0, config=_dumps(config),
                                          turn_taking=_dumps(turn_taking)))
        return evicted

    @staticmethod
    def _delete(conn: Any, ids: Sequence[str]) -> None:
        if not ids:
            return
        for t, col in ((turns_table, turns_table.c.session_id),
                       (decisions_table, decisions_table.c.session_id),
                       (messages_table, messages_table.c.session_id),
                       (sessions_table, sessions_table.c.id)):
            conn.execute(delete(t).where(col.in_(list(ids))))

    @staticmethod
    def _bury(conn: Any, closed: Sequence[tuple[str, str]], now: float) -> None:
        """Keep why the ``closed`` (id, why) sessions are gone, then prune to the newest
        ``KEEP_GONE`` (one query each, only when something was closed)."""
        if not closed:
            return
        g = gone_table
        ids = [sid for sid, _ in closed]
        conn.execute(delete(g).where(g.c.id.in_(ids)))
        conn.execute(insert(g), [{"id": sid, "why": why, "at": now} for sid, why in closed])
        old = select(g.c.id).order_by(g.c.at.desc(), g.c.id.desc()).offset(KEEP_GONE)
        conn.execute(delete(g).where(g.c.id.in_(old.scalar_subquery())))

    def delete(self, sid: str, why: str | None = None, now: float = 0.0) -> None:
        """Delete a session; with ``why`` (and the time), keep why it is gone (:meth:`gone`)."""
        with self._tx() as conn:
            self._delete(conn, [sid])
            if why is not None:
                self._bury(conn, [(sid, why)], now)

    def expire(self, now: float, ttl: float) -> list[str]:
        """Delete sessions idle for longer than ``ttl`` seconds (keeping why, as ``expired``);
        returns their ids."""
        s = sessions_table
        with self._tx() as conn:
            ids = [r[0] for r in conn.execute(select(s.c.id).where(s.c.last_used < now - ttl))]
            self._delete(conn, ids)
            self._bury(conn, [(sid, "expired") for sid in ids], now)
        return ids

    def gone(self, sid: str) -> str | None:
        """Why a session that no longer exists was closed (``expired``, ``quota``, ``cap``),
        None when it was not (or too long ago: only the last ``KEEP_GONE`` are kept)."""
        g = gone_table
        with self._read() as conn:
            return conn.execute(select(g.c.why).where(g.c.id == sid)).scalar_one_or_none()

    def count(self, used_since: float) -> int:
        """Sessions in the database used at or after ``used_since`` (the live ones: the
        expired ones stay until something sweeps them)."""
        q = select(func.count()).select_from(sessions_table).where(
            sessions_table.c.last_used >= used_since)
        with self._read() as conn:
            return int(conn.execute(q).scalar_one())

    def head(self, sid: str) -> tuple[int, float] | None:
        """(version, last_used) of a session, None when it does not exist."""
        s = sessions_table
        with self._read() as conn:
            row = conn.execute(select(s.c.version, s.c.last_used).where(s.c.id == sid)).first()
        return None if row is None else (int(row[0]), float(row[1]))

    def heads(self, sids: Sequence[str]) -> dict[str, tuple[int, float]]:
        """:meth:`head` of several sessions in one query (absent ones are left out)."""
        s = sessions_table
        with self._read() as conn:
            rows = conn.execute(select(s.c.id, s.c.version, s.c.last_used)
                                .where(s.c.id.in_(list(sids)))).all()
        return {str(r[0]): (int(r[1]), float(r[2])) for r in rows}

    def touch(self, sid: str, now: float) -> None:
        """Mark a session used now (reads count as use for the LRU cap and the TTL)."""
        s = sessions_table
        with self._tx() as conn:
            conn.execute(update(s).where(s.c.id == sid, s.c.last_used < now)
                         .values(last_used=now))

    def load(self, sid: str) -> StoredSession | None:
        """The session with its turns and decisions, in order (None when absent)."""
        s, t, d = sessions_table, turns_table, decisions_table
        with self._read() as conn:
            row = conn.execute(select(s).where(s.c.id == sid)).first()
            if row is None:
                return None
            turns = [Turn(int(r.idx), r.speaker, r.addressee, r.dialogue_act, float(r.start),
                          float(r.end), r.text)
                     for r in conn.execute(select(t).where(t.c.session_id == sid)
                                           .order_by(t.c.idx))]
            decisions = [json.loads(r.data) for r in conn.execute(
                select(d.c.data).where(d.c.session_id == sid).order_by(d.c.seq))]
        return StoredSession(row.id, row.client, float(row.created), float(row.last_used),
                             int(row.version), json.loads(row.config),
                             json.loads(row.turn_taking), turns, decisions)

    def append(self, sid: str, version: int, now: float, turns: Iterable[Turn],
               decisions: Iterable[tuple[int, dict[str, Any]]],
               turn_taking: dict[str, Any], messages: Sequence[str] = ()) -> bool:
        """Commit one acknowledged step (new turns, new ``(seq, decision)`` rows, the turn
        taker, the socket messages it sent, as JSON texts) if the session is still at
        ``version``; False when another writer got there first (or the session is gone):
        nothing is written then."""
        return self.append_many([(sid, version, now, list(turns), list(decisions),
                                  turn_taking, messages)])

    def append_many(self, steps: Sequence[tuple[Any, ...]]) -> bool:
        """Commit several steps (``append``'s arguments each) in ONE transaction (one fsync):
        all or nothing; False when any session moved on meanwhile."""
        turn_rows: list[dict[str, Any]] = []
        decision_rows: list[dict[str, Any]] = []
        message_rows: list[dict[str, Any]] = []
        pruned: list[tuple[str, int]] = []
        heads = [{"b_id": step[0], "b_version": step[1], "b_new": step[1] + 1,
                  "b_used": step[2], "b_tt": _dumps(step[5])} for step in steps]
        try:
            with self._tx() as conn:
                if len(heads) > 1 and self.engine.dialect.supports_sane_multi_rowcount:
                    if conn.execute(_BUMP, heads).rowcount != len(heads):  # one executemany
                        raise _Conflict
                else:
                    for h in heads:
                        if conn.execute(_BUMP, h).rowcount != 1:
                            raise _Conflict
                for sid, version, _, turns, decisions, _, *rest in steps:
                    turn_rows += [{"session_id": sid, "idx": x.turn, "speaker": x.speaker,
                                   "addressee": x.addressee, "dialogue_act": x.dialogue_act,
                                   "start": _finite(x.start), "end": _finite(x.end),
                                   "text": x.text} for x in turns]
                    decision_rows += [{"session_id": sid, "seq": seq, "data": _dumps(dec)}
                                      for seq, dec in decisions]
                    msgs = rest[0] if rest else ()
                    if msgs:
                        message_rows.append({"session_id": sid, "version": version + 1,
                                             "data": "[" + ",".join(msgs) + "]"})
                    if (version + 1) % KEEP_MESSAGES == 0:
                        pruned.append((sid, version + 1 - KEEP_MESSAGES))
                if turn_rows:
                    conn.execute(insert(turns_table), turn_rows)
                if decision_rows:
                    conn.execute(insert(decisions_table), decision_rows)
                if message_rows:
                    conn.execute(insert(messages_table), message_rows)
                m = messages_table
                for sid, upto in pruned:
                    conn.execute(delete(m).where(m.c.session_id == sid, m.c.version <= upto))
        except _Conflict:
            return False
        return True

    def messages_after(self, sid: str, version: int) -> list[tuple[int, list[str]]]:
        """(version, messages as JSON texts) of the session's steps after ``version``, in
        order."""
        m = messages_table
        with self._read() as conn:
            rows = conn.execute(select(m.c.version, m.c.data).where(
                m.c.session_id == sid, m.c.version > version).order_by(m.c.version)).all()
        return [(int(r[0]), [json.dumps(x, ensure_ascii=False, separators=(",", ":"))
                             for x in json.loads(r[1])]) for r in rows]


#: A session's version moves on by one, if it still is the one the writer read.
_BUMP = update(sessions_table).where(
    sessions_table.c.id == bindparam("b_id"),
    sessions_table.c.version == bindparam("b_version")).values(
    version=bindparam("b_new"), last_used=bindparam("b_used"),
    turn_taking=bindparam("b_tt"))


class _Conflict(Exception):
    """Another writer advanced the session first (rolls the transaction back)."""


def _finite(x: float) -> float:
    if not math.isfinite(x):
        raise ValueError(f"non-finite time {x!r}")
    return float(x)


_short = db_error
