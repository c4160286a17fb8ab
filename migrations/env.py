"""Alembic environment: batch mode (SQLite ALTER) and the service's naming convention.

The URL is, in order: a connection passed in ``config.attributes["connection"]`` (the service and
the tests), ``-x url=...``, ``config.attributes["url"]``, or ``GRASPDB_DATABASE_URL`` / the default
SQLite file from :class:`service.settings.Settings`.
"""

from __future__ import annotations

from alembic import context

from service.storage.db import make_engine
from service.storage.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.attributes.get("url")
    if url:
        return str(url)
    from service.settings import Settings

    return Settings().database_url


def _include_object(obj: object, name: str | None, type_: str, reflected: bool,
                    compare_to: object) -> bool:
    """Leave out the pgvector column and index (PostgreSQL only, not in the models)."""
    from service.storage.pgvector import PG_ONLY_NAMES

    return not (reflected and compare_to is None and name in PG_ONLY_NAMES)


def _configure(**kwargs: object) -> None:
    context.configure(
        target_metadata=target_metadata,
        render_as_batch=True,
        compare_type=True,
        include_object=_include_object,
        **kwargs,  # type: ignore[arg-type]
    )


def run_migrations_offline() -> None:
    _configure(url=_url(), literal_binds=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection=connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as connection:
            _configure(connection=connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
