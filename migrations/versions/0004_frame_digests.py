"""Integrity: a content digest of every motion's frames, and motions found damaged.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18

``frame_digests`` holds the digest (``blake3:<hex>``) of each motion's decoded frames (layout in
docs/integrity.md), written in the same transaction as the motion; every read of the
frames checks it.  ``damaged_motions`` lists motions whose frames failed their checks and
could not be restored (``motionlib repair``): they stay in the catalog, out of query
results.  Both are new tables rather than columns of ``motions``: DuckDB cannot drop a
column of a table other tables reference (``effectors``, ``variants``), so a column would
have no downgrade.  Digests of motions stored before this revision are computed by the
first writer that opens the library (``Library.open``), from the frames as they are then.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "frame_digests",
        sa.Column("motion_id", sa.BigInteger, primary_key=True, autoincrement=False),
        sa.Column("digest", sa.String, nullable=False),
    )
    op.create_table(
        "damaged_motions",
        sa.Column("motion_id", sa.BigInteger, primary_key=True, autoincrement=False),
        sa.Column("problem", sa.String, nullable=False),
        sa.Column("found_at", sa.DateTime, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("damaged_motions")
    op.drop_table("frame_digests")
