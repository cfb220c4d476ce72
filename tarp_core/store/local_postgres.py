"""A throwaway PostgreSQL server on 127.0.0.1, for tests, benchmarks and trying tarp on PostgreSQL.

    with LocalPostgres(folder) as server:          # initdb + pg_ctl start; stop and keep the folder
        url = server.create_database("runs")       # postgresql+psycopg://tarp:...@127.0.0.1:PORT/runs
        store = Store(url)

It uses the server binaries of Debian's `postgresql` package (`/usr/lib/postgresql/<v>/bin`, or
`initdb` and `pg_ctl` on PATH). PostgreSQL refuses to run as root, so as root it runs them as the
system user `postgres` (which that package creates), giving it the folder; the folder's parents
must then let that user through (`chmod o+x`). The server listens on 127.0.0.1 only, on a free
port, with password (SCRAM) authentication for the user `tarp`, and has no Unix socket.
`durable=False` turns off fsync and synchronous commit: fine for tests, wrong for measurements.

Anything that keeps the server from starting raises `PostgresUnavailable`, whose message says why
in one line (a test skips with it).
"""

import glob
import os
import re
import secrets
import shutil
import socket
import subprocess
import time
from pathlib import Path
from typing import List, Optional

SERVER_USER = "tarp"


class PostgresUnavailable(RuntimeError):
    """The local PostgreSQL server cannot be had here; the message says why."""


def server_bin_dir() -> Optional[Path]:
    """The folder of `initdb` and `pg_ctl`: the newest /usr/lib/postgresql/<v>/bin, else PATH's."""
    def version(path):
        match = re.search(r"/postgresql/(\d+)", path)
        return int(match.group(1)) if match else -1

    for folder in sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=version, reverse=True):
        if os.access(os.path.join(folder, "initdb"), os.X_OK) and os.access(os.path.join(folder, "pg_ctl"), os.X_OK):
            return Path(folder)
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if initdb and pg_ctl and Path(initdb).parent == Path(pg_ctl).parent:
        return Path(initdb).parent
    return None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class LocalPostgres:
    """A PostgreSQL server in `directory` (created if missing), started by `start()` or `with`."""

    def __init__(self, directory, *, durable: bool = True, max_connections: int = 200):
        self.directory = Path(directory).resolve()
        self.data = self.directory / "data"
        self.log = self.directory / "server.log"
        self.durable = durable
        self.max_connections = int(max_connections)
        self.password = secrets.token_hex(12)
        self.port: Optional[int] = None
        self.bin: Optional[Path] = None
        self._as_postgres = os.geteuid() == 0

    def __enter__(self) -> "LocalPostgres":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def url(self, database: str = "postgres", password: Optional[str] = None, port: Optional[int] = None) -> str:
        """The SQLAlchemy URL of a database on this server (another password or port: for tests)."""
        return (f"postgresql+psycopg://{SERVER_USER}:{self.password if password is None else password}"
                f"@127.0.0.1:{self.port if port is None else port}/{database}")

    # ---- life cycle ----------------------------------------------------------------------------

    def start(self, port: Optional[int] = None) -> None:
        """Start the server, on `port` (a restart keeps its clients' URLs) or a free one."""
        self.bin = server_bin_dir()
        if self.bin is None:
            raise PostgresUnavailable("PostgreSQL is not installed: no initdb/pg_ctl under "
                                      "/usr/lib/postgresql/*/bin or on PATH (apt-get install postgresql)")
        try:
            import psycopg  # noqa: F401
        except ImportError:
            raise PostgresUnavailable("the psycopg driver is not installed (pip install 'tarp[postgres]')") from None
        self.directory.mkdir(parents=True, exist_ok=True)
        if self._as_postgres:
            self._hand_folder_to_postgres()
        self._initdb()
        last_error = ""
        for _attempt in range(3):  # a free port can be taken between choosing it and binding it
            self.port = port or free_port()
            result = self._pg_ctl("start", "-w", "-t", "60", "-l", str(self.log), "-o", self._server_options())
            if result.returncode == 0:
                self._wait_ready()
                return
            last_error = self._log_tail() or _last_line(result)
        raise PostgresUnavailable(f"the PostgreSQL server in {self.data} did not start: {last_error}")

    def stop(self) -> None:
        """Stop the server (fast shutdown, then immediate); the folder is kept."""
        if self.port is None or not (self.data / "postmaster.pid").exists():
            return
        if self._pg_ctl("stop", "-m", "fast", "-w", "-t", "30").returncode != 0:
            self._pg_ctl("stop", "-m", "immediate", "-w", "-t", "30")
        self.port = None

    # ---- databases -----------------------------------------------------------------------------

    def execute(self, sql: str, database: str = "postgres") -> None:
        """Run one statement outside a transaction (CREATE/DROP DATABASE need that)."""
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=self.port, user=SERVER_USER, password=self.password,
                             dbname=database, autocommit=True, connect_timeout=10) as conn:
            conn.execute(sql)

    def create_database(self, name: str) -> str:
        """A new empty database; its URL."""
        if not re.fullmatch(r"[a-z_][a-z0-9_]{0,62}", name):
            raise ValueError(f"database name {name!r}: use lower-case letters, digits and _")
        self.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_database(self, name: str) -> None:
        self.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    # ---- internals -----------------------------------------------------------------------------

    def _server_options(self) -> str:
        options = ["-h 127.0.0.1", f"-p {self.port}", "-c unix_socket_directories=''",
                   f"-c max_connections={self.max_connections}"]
        if not self.durable:
            options += ["-c fsync=off", "-c synchronous_commit=off", "-c full_page_writes=off"]
        return " ".join(options)

    def _initdb(self) -> None:
        if (self.data / "PG_VERSION").exists():
            return  # a server made before in this folder: reuse it with its password
        password_file = self.directory / "password"
        password_file.write_text(self.password + "\n")
        if self._as_postgres:
            shutil.chown(password_file, "postgres")
        os.chmod(password_file, 0o600)
        result = self._command([str(self.bin / "initdb"), "-D", str(self.data), "-U", SERVER_USER,
                                f"--pwfile={password_file}", "--auth-local=trust",
                                "--auth-host=scram-sha-256", "-E", "UTF8", "--no-locale", "--no-sync"])
        password_file.unlink()
        if result.returncode != 0:
            raise PostgresUnavailable(f"initdb failed in {self.data}: {_last_line(result)}")

    def _pg_ctl(self, *args) -> subprocess.CompletedProcess:
        return self._command([str(self.bin / "pg_ctl"), "-D", str(self.data), *args])

    def _command(self, argv: List[str]) -> subprocess.CompletedProcess:
        if self._as_postgres:
            runuser = shutil.which("runuser")
            argv = ([runuser, "-u", "postgres", "--", *argv] if runuser
                    else ["su", "postgres", "-s", "/bin/sh", "-c", " ".join(_quote(a) for a in argv)])
        try:
            return subprocess.run(argv, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.TimeoutExpired) as err:
            raise PostgresUnavailable(f"{Path(argv[0]).name} could not run: {err}") from None

    def _hand_folder_to_postgres(self) -> None:
        """As root: the folder belongs to `postgres`, and every parent must let it through."""
        import pwd

        try:
            pwd.getpwnam("postgres")
        except KeyError:
            raise PostgresUnavailable("running as root and there is no system user 'postgres' to run the "
                                      "server as (Debian's postgresql package creates it)") from None
        shutil.chown(self.directory, "postgres", None)
        os.chmod(self.directory, 0o700)
        probe = self._command(["test", "-w", str(self.directory)])
        if probe.returncode != 0:
            blocked = next((str(p) for p in self.directory.parents if not os.stat(p).st_mode & 0o001), "a parent")
            raise PostgresUnavailable(f"user 'postgres' cannot reach {self.directory}: {blocked} is closed to "
                                      "other users (chmod o+x it)")

    def _wait_ready(self) -> None:
        import psycopg

        deadline = time.monotonic() + 30
        while True:
            try:
                self.execute("SELECT 1")
                return
            except psycopg.OperationalError as err:
                if time.monotonic() > deadline:
                    raise PostgresUnavailable(f"the PostgreSQL server on port {self.port} does not answer: "
                                              f"{str(err).strip().splitlines()[0]}") from None
                time.sleep(0.1)

    def _log_tail(self) -> str:
        try:
            lines = [line for line in self.log.read_text(errors="replace").splitlines() if line.strip()]
        except OSError:
            return ""
        return lines[-1] if lines else ""


def _last_line(result: subprocess.CompletedProcess) -> str:
    lines = [line for line in (result.stderr + "\n" + result.stdout).splitlines() if line.strip()]
    return lines[-1].strip() if lines else f"exit status {result.returncode}"


def _quote(arg: str) -> str:
    import shlex

    return shlex.quote(arg)
