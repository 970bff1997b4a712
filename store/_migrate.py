"""Running the catalog's Alembic migrations from code.

The scripts are located through the installed ``migrations`` package (never the
working directory), so ``motionlib db upgrade`` works from a wheel.  Migrations run
on a connection of the process that already holds the library's DuckDB lock.
"""

from __future__ import annotations

import io
from pathlib import Path

import sqlalchemy as sa
from alembic import command
from alembic.config import Config
from alembic.script import ScriptDirectory

from analysis import SchemaError


def script_location() -> Path:
    """Folder of the Alembic scripts (``env.py``, ``versions/``) inside the package."""
    import migrations

    return Path(migrations.__file__).resolve().parent


def alembic_config(connection: sa.Connection | None = None, *, stdout=None) -> Config:
    """An Alembic config built in code; ``connection`` is handed to ``env.py``."""
    cfg = Config(stdout=stdout or io.StringIO())
    cfg.set_main_option("script_location", str(script_location()))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def revisions() -> list[str]:
    """All revision ids, oldest first."""
    script = ScriptDirectory.from_config(alembic_config())
    return [rev.revision for rev in reversed(list(script.walk_revisions()))]


def head() -> str:
    script = ScriptDirectory.from_config(alembic_config())
    heads = script.get_heads()
    if len(heads) != 1:
        raise SchemaError(f"migrations have {len(heads)} heads {heads}; expected one")
    return heads[0]


def current(engine: sa.Engine) -> str | None:
    """Revision the database is at (None for an empty database).

    Reads ``alembic_version`` directly: Alembic's own lookup goes through reflection,
    which duckdb-engine does not support.
    """
    with engine.connect() as conn:
        exists = conn.execute(sa.text(
            "SELECT count(*) FROM information_schema.tables WHERE table_name = 'alembic_version'"
        )).scalar()
        if not exists:
            return None
        return conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()


def pending(engine: sa.Engine) -> list[str]:
    """Revisions not yet applied, oldest first."""
    revs = revisions()
    cur = current(engine)
    if cur is None:
        return revs
    if cur not in revs:
        raise SchemaError(f"the library is at revision {cur}, which this motionlib does not know "
                          "(written by a newer version?)")
    return revs[revs.index(cur) + 1:]


def upgrade(engine: sa.Engine, revision: str = "head") -> list[str]:
    """Apply migrations up to ``revision``; returns the revisions applied."""
    before = pending(engine)
    with engine.begin() as conn:
        command.upgrade(alembic_config(conn), revision)
    after = pending(engine)
    return [r for r in before if r not in after]


def downgrade(engine: sa.Engine, revision: str) -> list[str]:
    """Revert migrations down to ``revision`` (``"base"`` = empty); returns those reverted."""
    revs = revisions()
    cur = current(engine)
    if cur is None:
        return []
    if revision not in ("base", *revs) and not revision.startswith("-"):
        raise SchemaError(f"unknown revision {revision!r}; known: base, {', '.join(revs)}")
    with engine.begin() as conn:
        command.downgrade(alembic_config(conn), revision)
    new = current(engine)
    end = revs.index(new) + 1 if new is not None else 0
    return list(reversed(revs[end:revs.index(cur) + 1]))
