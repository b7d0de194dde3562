"""PostgreSQL: notify the API processes of every change to what the public reads return.

Each API process keeps its recent answers to `GET /v1/segments` and `/v1/segments/{id}` in
memory (app.store.memo) only while it LISTENs on `roadgrade_published`. Statement-level
triggers after INSERT, UPDATE and DELETE on `segments`, `segment_estimates` and
`segment_features` send one notification per statement: a JSON array of the segment ids the
statement touched, or "*" when that array would not fit a notification's payload (8,000 bytes)
and after a TRUNCATE. PostgreSQL delivers notifications when, and only if, the transaction
commits, so a rolled-back write tells nobody. Every writer (the store's code, an operator's
plain SQL, a migration) is covered; the memo drops what a notification concerns.

SQLite has no such triggers and its API keeps no memo.

Revision ID: 0008_published_notify
Revises: 0007_map_lines
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0008_published_notify"
down_revision: str | None = "0007_map_lines"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

CHANNEL = "roadgrade_published"  # app.store.async_reads.CHANNEL
# the longest JSON array a notification carries (PostgreSQL's payload limit is 8,000 bytes)
_MAX_PAYLOAD = 7900
_TABLES = ("segments", "segment_estimates", "segment_features")

_NOTIFY_ROWS = f"""
CREATE FUNCTION published_rows_changed() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    ids text;
BEGIN
    -- `changed_rows` is each trigger's transition table: the new rows after an INSERT or an
    -- UPDATE (a segment id never changes), the old rows after a DELETE
    SELECT json_agg(DISTINCT segment_id)::text INTO ids FROM changed_rows;
    IF ids IS NOT NULL THEN
        PERFORM pg_notify('{CHANNEL}', CASE WHEN length(ids) > {_MAX_PAYLOAD} THEN '*'
                                            ELSE ids END);
    END IF;
    RETURN NULL;
END $$
"""

_NOTIFY_ALL = f"""
CREATE FUNCTION published_all_changed() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('{CHANNEL}', '*');
    RETURN NULL;
END $$
"""


def _triggers(table: str) -> list[str]:
    out = []
    for event, rows in (("INSERT", "NEW"), ("UPDATE", "NEW"), ("DELETE", "OLD")):
        out.append(
            f"CREATE TRIGGER published_notify_{event.lower()} AFTER {event} ON {table} "
            f"REFERENCING {rows} TABLE AS changed_rows FOR EACH STATEMENT "
            "EXECUTE FUNCTION published_rows_changed()"
        )
    out.append(
        f"CREATE TRIGGER published_notify_truncate AFTER TRUNCATE ON {table} "
        "FOR EACH STATEMENT EXECUTE FUNCTION published_all_changed()"
    )
    return out


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute(_NOTIFY_ROWS)
    op.execute(_NOTIFY_ALL)
    for table in _TABLES:
        for trigger in _triggers(table):
            op.execute(trigger)


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table in _TABLES:
        for event in ("insert", "update", "delete", "truncate"):
            op.execute(f"DROP TRIGGER published_notify_{event} ON {table}")
    op.execute("DROP FUNCTION published_rows_changed()")
    op.execute("DROP FUNCTION published_all_changed()")
