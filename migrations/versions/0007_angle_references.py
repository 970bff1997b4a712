"""``angle_references``: which joints' strings are reference-relative, and the reference.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22

One representation per joint, chosen at ingest and used by every reader (docs/store.md,
"Which angles the strings are of"; docs/mom.md, "One structure per joint"): for a joint
whose Euler channels sit near gimbal lock (median |middle angle| above 60 deg), the
library's strings of its three rotation channels are those of its angles relative to a
reference posture (``R_ref`` and principal axes, the angles MoM solves in); every other
joint keeps the file's channels.  One row per motion analysed under that rule:

* ``reference`` is the JSON of :class:`retarget.modification.AngleReference` (threshold,
  and per converted joint ``R_ref``, the axes and the middle angle; ``{}`` joints: every
  string is of the file's channels);
* ``reference_of`` is the motion whose mean posture it is: NULL for the motion's own (an
  ingested file), the source's for a stored variant (which is analysed with its
  source's reference, so a variant keeps its source's strings where MoM kept them);
* ``n_joints`` counts the converted joints.

No foreign key to ``motions`` (it would block DuckDB ALTERs of that table, as for
``frame_digests``).  Motions stored before this revision have no row: their strings are
of the file's channels until ``motionlib analyze`` re-analyses them under the rule and
stores their references (:func:`store.ingest.analyze`).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "angle_references",
        sa.Column("motion_id", sa.BigInteger, primary_key=True, autoincrement=False),
        sa.Column("reference_of", sa.BigInteger),
        sa.Column("n_joints", sa.Integer, nullable=False),
        sa.Column("reference", sa.String, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("angle_references")
