"""A throwaway PostgreSQL server for the tests.

``HIBRIDGE_TEST_POSTGRES_URL`` (a SQLAlchemy URL) is used when set; otherwise, when the server
binaries are installed (Debian: ``apt-get install postgresql``, found under
``/usr/lib/postgresql/*/bin``), a private cluster is created with ``initdb`` under a temporary
directory, listening on a free loopback port and a Unix socket in that directory, and removed
at the end. As root (CI), the cluster runs as the ``postgres`` user (initdb refuses root).
Without either, :func:`start` returns the reason to skip.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path

ENV = "HIBRIDGE_TEST_POSTGRES_URL"


def _bindir() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"),
                   key=lambda p: [int(x) for x in Path(p).parts[-3].split(".") if x.isdigit()])
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Cluster:
    url: str
    directory: Path | None = None
    _pg_ctl: list[str] = field(default_factory=list)

    def stop(self) -> None:
        if self.directory is None:
            return
        subprocess.run([*self._pg_ctl, "-m", "immediate", "stop"], capture_output=True,
                       timeout=60)
        shutil.rmtree(self.directory, ignore_errors=True)
        self.directory = None

    def database(self) -> str:
        """A new empty database on the server (tests do not see each other's tables)."""
        from sqlalchemy import create_engine, text
        from sqlalchemy.engine import make_url

        name = "t_" + uuid.uuid4().hex[:12]
        engine = create_engine(self.url, isolation_level="AUTOCOMMIT")
        with engine.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        engine.dispose()
        return make_url(self.url).set(database=name).render_as_string(hide_password=False)


def start() -> Cluster | str:
    """A running server (a Cluster) or the reason there is none."""
    url = os.environ.get(ENV)
    if url:
        return Cluster(url)
    bindir = _bindir()
    if bindir is None:
        return ("PostgreSQL is not installed (apt-get install postgresql; .ci/run does it) and "
                f"{ENV} is not set")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "the PostgreSQL driver is missing (pip install 'psycopg[binary]')"
    prefix: list[str] = []
    tmp = Path(tempfile.mkdtemp(prefix="hibridge-pg-"))
    if os.geteuid() == 0:
        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            shutil.rmtree(tmp, ignore_errors=True)
            return "running as root and there is no 'postgres' user to run initdb as"
        os.chown(tmp, user.pw_uid, user.pw_gid)
        runuser = shutil.which("runuser")
        prefix = [runuser, "-u", "postgres", "--"] if runuser else \
            ["su", "postgres", "-s", "/bin/sh", "-c"]
        if not runuser:
            shutil.rmtree(tmp, ignore_errors=True)
            return "running as root without runuser to start PostgreSQL as 'postgres'"
    data = tmp / "data"
    port = _free_port()
    try:
        subprocess.run([*prefix, str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U",
                        "hibridge", "-E", "UTF8", "--no-sync"], check=True,
                       capture_output=True, timeout=120)
        pg_ctl = [*prefix, str(bindir / "pg_ctl"), "-D", str(data)]
        opts = (f"-c listen_addresses=127.0.0.1 -p {port} -k {tmp} -c fsync=off "
                f"-c max_connections=200 -c shared_buffers=32MB")
        subprocess.run([*pg_ctl, "-o", opts, "-l", str(tmp / "server.log"), "-w", "-t", "60",
                        "start"], check=True, capture_output=True, timeout=120)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as e:
        detail = getattr(e, "stderr", b"") or b""
        shutil.rmtree(tmp, ignore_errors=True)
        return f"could not start a throwaway PostgreSQL: {e} {detail.decode(errors='replace')}"
    return Cluster(f"postgresql+psycopg://hibridge@127.0.0.1:{port}/postgres", tmp, pg_ctl)
