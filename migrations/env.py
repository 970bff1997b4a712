"""Alembic environment for the library catalog (DuckDB through duckdb-engine).

motionlib passes an open SQLAlchemy connection in ``config.attributes["connection"]``
(store/_migrate.py), so that migrations run inside the process that holds the
library's one-writer lock.  Run by hand, ``-x lib=DIR`` names the library.
"""

from __future__ import annotations

from pathlib import Path

import sqlalchemy as sa
from alembic import context
from alembic.ddl.impl import DefaultImpl


class DuckDBImpl(DefaultImpl):
    """Alembic has no built-in DuckDB implementation (KeyError: 'duckdb' without it).

    DuckDB's DDL is transactional, so a failed migration rolls back completely.
    """

    __dialect__ = "duckdb"
    transactional_ddl = True


config = context.config


def _url() -> str:
    lib = context.get_x_argument(as_dictionary=True).get("lib")
    if lib:
        return f"duckdb:///{Path(lib) / 'catalog.duckdb'}"
    url = config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("no database: pass -x lib=DIR")
    return url


def run_migrations_offline() -> None:
    context.configure(url=_url(), literal_binds=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        context.configure(connection=connection, transaction_per_migration=False)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = sa.create_engine(_url())
    with engine.connect() as conn:
        context.configure(connection=conn)
        with context.begin_transaction():
            context.run_migrations()
    engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
