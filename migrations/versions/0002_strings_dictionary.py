"""Move SMSR strings into a dictionary table ``strings`` with symbol counts.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13

A library of a million motions holds tens of millions of structure rows but only
thousands of distinct strings; a dictionary makes the rows smaller and lets a search
filter on ``n_segments``/``n_u``/``n_d``/``n_s`` once per distinct string.

This is a data migration: existing structure rows keep their strings (through
``string_id``), and the downgrade writes them back inline.  The table is rebuilt by
copying (not ALTERed) so the result has exactly the models' column order and NOT NULLs,
whatever DuckDB's ALTER limits (NOTES-deps.md) allow on the version at hand.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.execute("CREATE SEQUENCE strings_id_seq")
    op.create_table(
        "strings",
        sa.Column("id", sa.BigInteger, primary_key=True,
                  server_default=sa.text("nextval('strings_id_seq')")),
        sa.Column("string", sa.String, nullable=False, unique=True),
        sa.Column("n_segments", sa.Integer, nullable=False),
        sa.Column("n_u", sa.Integer, nullable=False),
        sa.Column("n_d", sa.Integer, nullable=False),
        sa.Column("n_s", sa.Integer, nullable=False),
    )
    op.execute(
        """
        INSERT INTO strings (string, n_segments, n_u, n_d, n_s)
        SELECT string, length(string),
               length(string) - length(replace(string, 'U', '')),
               length(string) - length(replace(string, 'D', '')),
               length(string) - length(replace(string, 'S', ''))
        FROM (SELECT DISTINCT string FROM structures ORDER BY string)
        """
    )
    # Rebuild rather than ALTER ... SET NOT NULL so the final column order matches the
    # models (string_id after name_id) and the new column is NOT NULL from the start.
    op.execute(
        """
        CREATE TABLE structures_new (
            param_set_id INTEGER NOT NULL,
            motion_id BIGINT NOT NULL,
            channel_idx INTEGER NOT NULL,
            name_id INTEGER NOT NULL,
            string_id BIGINT NOT NULL,
            boundary_frames BIGINT[] NOT NULL,
            boundary_times DOUBLE[] NOT NULL,
            boundary_values DOUBLE[] NOT NULL
        )
        """
    )
    op.execute(
        """
        INSERT INTO structures_new
        SELECT s.param_set_id, s.motion_id, s.channel_idx, s.name_id, d.id,
               s.boundary_frames, s.boundary_times, s.boundary_values
        FROM structures s JOIN strings d ON d.string = s.string
        ORDER BY s.param_set_id, s.motion_id, s.channel_idx
        """
    )
    op.drop_table("structures")
    op.rename_table("structures_new", "structures")


def downgrade() -> None:
    op.execute(
        """
        CREATE TABLE structures_old (
            param_set_id INTEGER NOT NULL,
            motion_id BIGINT NOT NULL,
            channel_idx INTEGER NOT NULL,
            name_id INTEGER NOT NULL,
            string VARCHAR NOT NULL,
            n_segments INTEGER NOT NULL,
            boundary_frames BIGINT[] NOT NULL,
            boundary_times DOUBLE[] NOT NULL,
            boundary_values DOUBLE[] NOT NULL
        )
        """
    )
    op.execute(
        """
        INSERT INTO structures_old
        SELECT s.param_set_id, s.motion_id, s.channel_idx, s.name_id, d.string, d.n_segments,
               s.boundary_frames, s.boundary_times, s.boundary_values
        FROM structures s JOIN strings d ON d.id = s.string_id
        ORDER BY s.param_set_id, s.motion_id, s.channel_idx
        """
    )
    op.drop_table("structures")
    op.rename_table("structures_old", "structures")
    op.drop_table("strings")
    op.execute("DROP SEQUENCE strings_id_seq")
