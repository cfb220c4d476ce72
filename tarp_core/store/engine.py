"""Engine set-up and schema migration for the experiment store.

SQLite is tuned for several processes writing at once: WAL journal, a 30 s busy
timeout, foreign keys on, and transactions that tarp opens itself so that a
writing transaction takes the write lock at its start (`BEGIN IMMEDIATE`, see
`write_engine`); without that, a reader that later writes can fail at once with
"database is locked" instead of waiting.

PostgreSQL goes through psycopg 3 (`pip install 'tarp[postgres]'`): `postgresql://` and
`postgres://` URLs mean `postgresql+psycopg://`. A server that cannot be reached, a wrong
password or a missing database is BadInput (one line) when the store opens.

The schema is created and upgraded only by the Alembic migrations in
`runs.db-schema/`, run on open. Opening an up-to-date store costs one query.
"""

import ast
import os
import re
import time
import weakref
from pathlib import Path
from typing import Optional

from sqlalchemy import create_engine, event, inspect, text
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.exc import ArgumentError, DisconnectionError, NoSuchModuleError, SQLAlchemyError

from tarp_core.errors import BadInput, TarpError

BUSY_TIMEOUT_S = 30.0
CONNECT_TIMEOUT_S = 10  # a database server that does not answer fails the open after this long
_WRITE_OPTION = "tarp_write"


def schema_dir() -> Path:
    """The Alembic script directory: `runs.db-schema/` beside the `tarp_core` package."""
    import tarp_core

    return Path(tarp_core.__file__).resolve().parents[1] / "runs.db-schema"


_SECRET_QUERY = re.compile(r"pass|secret|token", re.IGNORECASE)  # query keys that carry credentials
_SECRET_TEXT = re.compile(r"(://[^/@:]*:)[^/@]*(@)|((?:pass|secret|token)\w*=)[^&]*", re.IGNORECASE)


def display_url(url) -> str:
    """A store URL as it may be shown: the password of its user part and of any credential in its query
    string (`?password=...`) as ***; a URL that does not parse has those parts masked the same way."""
    try:
        text = (url if isinstance(url, URL) else make_url(str(url))).render_as_string(hide_password=True)
    except (ArgumentError, ValueError):  # ValueError: a port that is not a number
        text = str(url)
    return _SECRET_TEXT.sub(lambda m: f"{m.group(1)}***{m.group(2)}" if m.group(1) else f"{m.group(3)}***", text)


def without_password(url) -> str:
    """`url` with no password at all (neither the user part's nor the query string's): what goes to
    workers and tasks, which take the password from the environment (libpq's PGPASSWORD or ~/.pgpass)."""
    parsed = parse_url(url)
    query = {k: v for k, v in parsed.query.items() if not _SECRET_QUERY.search(k)}
    return parsed._replace(password=None, query=query).render_as_string(hide_password=False)  # set() keeps a None


def password_of(url) -> Optional[str]:
    """The password a store URL carries (its user part's, else a `password` query entry), or None."""
    parsed = parse_url(url)
    if parsed.password is not None:
        return str(parsed.password)
    value = parsed.query.get("password")
    return value if isinstance(value, str) else None


def parse_url(url) -> URL:
    """An SQLAlchemy URL, or BadInput saying what a store URL looks like."""
    try:
        parsed = make_url(str(url))
    except (ArgumentError, ValueError) as err:  # ValueError: a port that is not a number
        what = "its port is not a number" if isinstance(err, ValueError) else "expected an SQLAlchemy URL such as " \
            "sqlite:///runs.db or postgresql://user@host/dbname"
        raise BadInput(f"bad store URL {display_url(url)!r}; {what}") from None
    if parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database.startswith("~"):
        parsed = parsed.set(database=os.path.expanduser(parsed.database))
    if parsed.drivername in ("postgresql", "postgres"):  # the driver tarp ships for: psycopg 3
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed


def absolute_url(url) -> str:
    """`url` with a relative SQLite path made absolute (so processes in other folders, or on the nodes of
    a cluster that share the filesystem, open the same file); other URLs unchanged, password kept."""
    parsed = parse_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database != ":memory:" \
            and not os.path.isabs(parsed.database):
        parsed = parsed.set(database=os.path.abspath(parsed.database))
    return parsed.render_as_string(hide_password=False)


# SQLite files this process has opened for writing, and its read-only engines of each file. A read-only
# connection beside writers of the same file in one process lost their writes (an immutable one takes no
# locks, and closing its descriptor drops every POSIX lock the process holds on the file; the tiny recipes'
# runs vanished with plain mode=ro too): so once a process writes a file, its readers of that file connect
# as the writers do (they still write nothing), and a writer's engine first closes the read-only connections.
_WRITTEN_PATHS: set = set()
_READ_ONLY_ENGINES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()  # engine -> resolved path


def readonly_sqlite_uri(path) -> str:
    """An SQLite `file:` URI that reads `path` without writing in it or beside it: mode=ro, and for a
    WAL-mode file that no writer holds open (no -wal file beside it, none in this process) immutable=1
    as well, because a read-only reader of a WAL file creates -wal and -shm files it cannot remove (and
    cannot open the file at all where the folder is not writable). A writer keeps its -wal file while it
    is connected, so a store being written is read through the usual shared-memory locks."""
    from urllib.parse import quote

    path = Path(path).resolve()
    uri = f"file:{quote(str(path))}?mode=ro"
    if _is_wal_file(path) and not Path(f"{path}-wal").exists() and str(path) not in _WRITTEN_PATHS:
        uri += "&immutable=1"
    return uri


def _writing(path) -> None:
    """Record that this process writes the SQLite file `path`; close its immutable readers first."""
    path = str(Path(path).resolve())
    _WRITTEN_PATHS.add(path)
    for engine, read in list(_READ_ONLY_ENGINES.items()):
        if read == path:
            engine.dispose()  # their next connection reads through the locks (readonly_sqlite_uri)


def _is_wal_file(path: Path) -> bool:
    """Whether the SQLite file's header says WAL journal mode (bytes 18 and 19 are 2)."""
    with open(path, "rb") as fh:
        header = fh.read(20)
    return len(header) == 20 and header[18] == 2


def create_store_engine(url, read_only: bool = False) -> Engine:
    """An Engine for `url` with tarp's SQLite settings; BadInput for an unusable URL. `read_only`: an SQLite
    file is opened through readonly_sqlite_uri (BadInput when it does not exist: nothing is created), a
    PostgreSQL session is read-only."""
    parsed = parse_url(url)
    is_sqlite = parsed.get_backend_name() == "sqlite"
    if is_sqlite and read_only and parsed.database and str(Path(parsed.database).resolve()) in _WRITTEN_PATHS:
        # This process writes the file already (a library user, a test): a second, read-only connection
        # beside its writers lost their writes (measured: the tiny recipes' runs vanished); read through the
        # writer's settings instead, which the writer has applied to the file already.
        read_only = False
    if is_sqlite and read_only:
        import sqlite3

        if not parsed.database or parsed.database == ":memory:" or not Path(parsed.database).is_file():
            raise BadInput(f"no store at {parsed.database or ':memory:'}: nothing has run against it yet "
                           "(or --db / TARP_DB names another)")
        path = parsed.database

        def connect():  # chosen at each connect: once this process writes the file, as its writers do
            if str(Path(path).resolve()) in _WRITTEN_PATHS:
                return sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, check_same_thread=False)
            return sqlite3.connect(readonly_sqlite_uri(path), uri=True, timeout=BUSY_TIMEOUT_S,
                                   check_same_thread=False)

        kwargs = {"creator": connect}
        parsed = parsed.set(database=None)  # the creator opens the file
    elif is_sqlite:
        kwargs = {"connect_args": {"timeout": BUSY_TIMEOUT_S}}
        if parsed.database and parsed.database != ":memory:" and not read_only:
            _writing(parsed.database)
    else:
        kwargs = {"pool_pre_ping": True}
        if parsed.get_backend_name() == "postgresql" and "connect_timeout" not in parsed.query:
            kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT_S}
    try:
        engine = create_engine(parsed, **kwargs)
    except NoSuchModuleError:
        raise BadInput(f"bad store URL {display_url(parsed)!r}: unknown database kind "
                       f"{parsed.drivername!r}; use e.g. sqlite:///runs.db or postgresql://...") from None
    except ModuleNotFoundError as err:
        hint = (" (pip install 'tarp[postgres]')" if parsed.get_backend_name() == "postgresql" else "")
        raise BadInput(f"store URL {display_url(parsed)!r} needs the Python package "
                       f"{err.name!r}; install it to use this database{hint}") from None
    if is_sqlite and read_only:
        _READ_ONLY_ENGINES[engine] = str(Path(path).resolve())
    if is_sqlite:
        _tune_sqlite(engine, read_only)
    elif read_only:
        _read_only_sessions(engine)
    _guard_fork(engine)
    return engine


def _read_only_sessions(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def on_connect(dbapi_connection, _record):
        with dbapi_connection.cursor() as cursor:
            cursor.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
        dbapi_connection.commit()


def write_engine(engine: Engine) -> Engine:
    """The same engine (and pool) whose transactions start by taking the write lock."""
    return engine.execution_options(**{_WRITE_OPTION: True})


def _set_wal(cursor) -> None:
    """Switch to WAL (a no-op on ":memory:" and once the file is WAL). The switch needs an exclusive
    lock, and SQLite answers "database is locked" at once, without the busy handler, while another
    process creates or converts the same fresh file: so wait and retry, up to the busy timeout."""
    import sqlite3

    deadline = time.monotonic() + BUSY_TIMEOUT_S
    while True:
        try:
            cursor.execute("PRAGMA journal_mode = WAL")
            return
        except sqlite3.OperationalError as err:
            if "locked" not in str(err) or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _tune_sqlite(engine: Engine, read_only: bool = False) -> None:
    @event.listens_for(engine, "connect")
    def on_connect(dbapi_connection, _record):
        # Stop pysqlite from issuing its own BEGIN (see "begin" below).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        if not read_only:  # a reader leaves the file's journal mode as it is
            _set_wal(cursor)
            cursor.execute("PRAGMA synchronous = NORMAL")  # durable enough with WAL, much faster
        cursor.execute("PRAGMA foreign_keys = ON")
        cursor.close()

    @event.listens_for(engine, "begin")
    def on_begin(connection):
        immediate = connection.get_execution_options().get(_WRITE_OPTION, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")


# Connections a forked child inherited: kept referenced so that they are never closed in the
# child (closing an SQLite handle copied by fork can disturb the parent's locks and WAL).
_INHERITED_CONNECTIONS = []


def _guard_fork(engine: Engine) -> None:
    """Never reuse a pooled connection in a forked child (SQLAlchemy's documented recipe)."""

    @event.listens_for(engine, "connect")
    def on_connect(_dbapi_connection, record):
        record.info["pid"] = os.getpid()

    @event.listens_for(engine, "checkout")
    def on_checkout(dbapi_connection, record, proxy):
        if record.info.get("pid") != os.getpid():
            _INHERITED_CONNECTIONS.append(dbapi_connection)
            record.dbapi_connection = proxy.dbapi_connection = None
            raise DisconnectionError("connection belongs to another process")


# ---- migrations -------------------------------------------------------------------------------

_HEADS_CACHE = {}


def _alembic_config(connection=None):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(schema_dir()).replace("%", "%%"))
    cfg.set_main_option("path_separator", "os")
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def head_revisions() -> tuple:
    """The head revision(s) of `runs.db-schema/versions/` (read once per process).

    Read from the files' `revision` / `down_revision` assignments with `ast`, because
    importing Alembic costs more than the rest of opening an up-to-date store; a test
    checks this agrees with Alembic's own ScriptDirectory.
    """
    if "heads" not in _HEADS_CACHE:
        versions = schema_dir() / "versions"
        if not versions.is_dir():
            raise TarpError(f"the store's migrations are missing: no {versions}; tarp must run from "
                            "its source tree or an editable install (pip install -e .)")
        revisions, parents = set(), set()
        for path in versions.glob("*.py"):
            fields = _revision_fields(path)
            if fields.get("revision"):
                revisions.add(fields["revision"])
                down = fields.get("down_revision") or ()
                parents.update((down,) if isinstance(down, str) else down)
        _HEADS_CACHE["heads"] = tuple(sorted(revisions - parents))
    return _HEADS_CACHE["heads"]


def _revision_fields(path: Path) -> dict:
    fields = {}
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
            if name in ("revision", "down_revision"):
                try:
                    fields[name] = ast.literal_eval(node.value)
                except ValueError:
                    pass
    return fields


def current_revisions(engine: Engine) -> tuple:
    """The revision(s) recorded in the database; () for an empty database."""
    with engine.connect() as connection:
        if not inspect(connection).has_table("alembic_version"):
            return ()
        return tuple(sorted(connection.execute(text("SELECT version_num FROM alembic_version")).scalars()))


def reachable_revisions(engine: Engine, shown: str) -> tuple:
    """current_revisions, or BadInput (one line, the store as `shown`) when the store cannot be opened."""
    try:
        return current_revisions(engine)
    except SQLAlchemyError as err:
        raise BadInput(f"cannot open store {shown}: {_reason(err)}") from None


def migrate(engine: Engine) -> None:
    """Upgrade the database to the head schema; cheap when it is already there.

    Concurrent first opens are safe: the upgrade runs in a transaction that holds the
    write lock (SQLite) or an advisory lock (PostgreSQL), and Alembic reads the current
    revision inside it, so the second process finds the work done.
    """
    url = display_url(engine.url)
    heads = head_revisions()
    current = reachable_revisions(engine, url)
    if current == heads:
        return
    _refuse_unknown_revisions(current, url)
    from alembic import command

    try:
        with write_engine(engine).connect() as connection:
            with connection.begin():
                if engine.dialect.name == "postgresql":
                    connection.execute(text("SELECT pg_advisory_xact_lock(7261000)"))
                command.upgrade(_alembic_config(connection), "head")
    except SQLAlchemyError as err:
        raise BadInput(f"cannot migrate store {url}: {_reason(err)}") from None


def _refuse_unknown_revisions(current, url):
    from alembic.script import ScriptDirectory

    known = {rev.revision for rev in ScriptDirectory.from_config(_alembic_config()).walk_revisions()}
    unknown = [rev for rev in current if rev not in known]
    if unknown:
        raise BadInput(f"store {url} has schema revision {', '.join(unknown)}, which this tarp does not "
                       "know; it was written by a newer tarp: upgrade tarp to use it")


def _reason(err: SQLAlchemyError) -> str:
    orig = getattr(err, "orig", None)
    return str(orig if orig is not None else err).strip().splitlines()[0]
