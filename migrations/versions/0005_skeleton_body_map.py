"""``skeleton_body_maps``: the user's landmark -> joint map stored with a skeleton.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18

``motionlib ingest --body-map FILE.json`` gives landmarks the naming rules miss or
get wrong; later commands (retarget, simulate, validate, skeleton) read it from here
instead of asking for the flag again.  A skeleton without a row has the rules alone.
A table of its own, not a column of ``skeletons``: DuckDB cannot ALTER a table that
other tables reference (``motions.skeleton_id``), so a column could not be dropped on
downgrade without rebuilding every table.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "skeleton_body_maps",
        sa.Column("skeleton_id", sa.BigInteger, sa.ForeignKey("skeletons.id"), primary_key=True),
        sa.Column("body_map", sa.String, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("skeleton_body_maps")
