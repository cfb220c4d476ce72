"""Alembic environment of the experiment store.

tarp runs it programmatically (`tarp_core.store.engine.migrate`), handing over an open
connection in `config.attributes["connection"]`. By hand, from the repository root:

    alembic -c runs.db-schema/alembic.ini upgrade head          # the store at sqlalchemy.url
    alembic -c runs.db-schema/alembic.ini -x db=URL upgrade head  # another store
    alembic -c runs.db-schema/alembic.ini revision --autogenerate -m "what changes"
"""

from alembic import context

from tarp_core.store.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    return context.get_x_argument(as_dictionary=True).get("db") or config.get_main_option("sqlalchemy.url")


def _configure(**kwargs) -> None:
    # render_as_batch: SQLite cannot ALTER most things; batch mode copies the table instead.
    context.configure(target_metadata=target_metadata, render_as_batch=True, compare_type=True, **kwargs)


def run_offline() -> None:
    _configure(url=_url(), literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection=connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    from tarp_core.store.engine import create_store_engine, write_engine

    engine = create_store_engine(_url())
    try:
        with write_engine(engine).connect() as connection:
            _configure(connection=connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
