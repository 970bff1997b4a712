"""``skeletons.body_map``: the user's landmark -> joint map stored with a skeleton.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18

``motionlib ingest --body-map FILE.json`` gives landmarks the naming rules miss or
get wrong; later commands (retarget, simulate, validate, skeleton) read it from here
instead of asking for the flag again.  NULL means: the rules alone.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("skeletons", sa.Column("body_map", sa.String(), nullable=True))


def downgrade() -> None:
    op.drop_column("skeletons", "body_map")
