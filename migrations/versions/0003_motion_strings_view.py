"""The ``motion_strings`` view: every channel's string with its motion, for plain DuckDB.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13

Power users query a library from plain DuckDB (``duckdb library/catalog.duckdb``);
the view must be there from the first ingest, not only after the first ``motionlib
search`` of a writable library created it.  The SQL is frozen here as it was at this
revision (a migration must not follow later code).
"""

from __future__ import annotations

from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

VIEW = """
CREATE OR REPLACE VIEW motion_strings AS
SELECT m.id AS motion_id, m.name AS motion, m.version, m.name || '@' || m.version AS ref,
       m.category, m.subject, s.param_set_id, s.channel_idx, cn.name AS channel, cn.joint,
       cn.kind, st.string, st.n_segments, st.n_u, st.n_d, st.n_s,
       m.superseded_by IS NULL AS is_current
FROM structures s
JOIN motions m ON m.id = s.motion_id
JOIN channel_names cn ON cn.id = s.name_id
JOIN strings st ON st.id = s.string_id
"""


def upgrade() -> None:
    op.execute(VIEW)


def downgrade() -> None:
    op.execute("DROP VIEW IF EXISTS motion_strings")
