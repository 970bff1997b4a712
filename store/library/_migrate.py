"""Running the catalog's Alembic migrations from code.

The scripts are located through the installed ``migrations`` package (never the
working directory), so ``motionlib db upgrade`` works from a wheel.  Migrations run
on a connection of the process that already holds the library's DuckDB lock.
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis import SchemaError

if TYPE_CHECKING:
    import duckdb
    import sqlalchemy as sa
    from alembic.config import Config

# Alembic and SQLAlchemy take a quarter of a second to import.  Opening a library that
# is already at the head revision needs neither (see quick_head / quick_current), so
# they are imported only where a migration is looked at or run.


def script_location() -> Path:
    """Folder of the Alembic scripts (``env.py``, ``versions/``) inside the package."""
    import migrations

    return Path(migrations.__file__).resolve().parent


def alembic_config(connection: sa.Connection | None = None, *, stdout: Any = None) -> Config:
    """An Alembic config built in code; ``connection`` is handed to ``env.py``."""
    from alembic.config import Config

    cfg = Config(stdout=stdout or io.StringIO())
    cfg.set_main_option("script_location", str(script_location()))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def revisions() -> list[str]:
    """All revision ids, oldest first."""
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(alembic_config())
    return [rev.revision for rev in reversed(list(script.walk_revisions()))]


def head() -> str:
    from alembic.script import ScriptDirectory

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
    import sqlalchemy as sa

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
    from alembic import command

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
    from alembic import command

    with engine.begin() as conn:
        command.downgrade(alembic_config(conn), revision)
    new = current(engine)
    end = revs.index(new) + 1 if new is not None else 0
    return list(reversed(revs[end:revs.index(cur) + 1]))


_REVISION = re.compile(r"^revision\s*=\s*[\"']([^\"']+)[\"']\s*$", re.MULTILINE)
_DOWN = re.compile(r"^down_revision\s*=\s*(?:None|[\"']([^\"']+)[\"'])\s*$", re.MULTILINE)


def quick_head() -> str | None:
    """:func:`head` read from the revision files' ``revision = "..."`` and
    ``down_revision = ...`` lines, without importing Alembic; None when the files are
    not that plain (a merge, a tuple of parents), and the caller asks Alembic.  A test
    checks it equals :func:`head`."""
    revs: set[str] = set()
    parents: set[str] = set()
    for path in (script_location() / "versions").glob("*.py"):
        text = path.read_text(encoding="utf-8")
        rev, down = _REVISION.findall(text), _DOWN.findall(text)
        if not rev and not down:
            continue  # not a revision (``__init__.py``)
        if len(rev) != 1 or len(down) != 1:
            return None
        revs.add(rev[0])
        if down[0]:
            parents.add(down[0])
    heads = revs - parents
    return heads.pop() if len(heads) == 1 else None


def quick_current(con: duckdb.DuckDBPyConnection) -> str | None:
    """:func:`current` on the raw DuckDB connection (no SQLAlchemy engine needed)."""
    # asking for the row and catching a missing table costs ~1 ms; a look at
    # information_schema.tables took 30-45 ms (duckdb_tables() 5-10 ms), which every
    # command and every web request (one open each) paid
    import duckdb

    try:
        row = con.execute("SELECT version_num FROM alembic_version").fetchone()
    except duckdb.CatalogException:
        return None
    return None if row is None else row[0]
