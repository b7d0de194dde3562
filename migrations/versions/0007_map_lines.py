"""PostgreSQL: `map_lines`, what a vector tile draws of each segment, kept by triggers.

A tile used to join every candidate segment to its estimate, project it to Web Mercator and
round its attributes, for each request: at zoom 8 over 100,000 segments that was ~36,000
joined rows to keep 3,000 a layer. `map_lines` holds, per segment, its line already in Web
Mercator (EPSG:3857), its length (metres, for the zoom's cap: longest first), the estimate's
device count (the k-anonymity rule is applied when the tile is read) and the attributes exactly
as the tile shows them (length to 0.1 m, mean grade in degrees to 0.001 and in percent to 0.01,
steepest bin in degrees to 0.001). Two indexes let the planner read a tile either way: the
GiST index on the Mercator line (a deep tile, a few hundred lines) or the length order (a
low-zoom tile over many lines stops after the cap).

Triggers keep it: a statement-level trigger after INSERT on `segments` adds the new lines, a
row trigger after an UPDATE that changes a line or its length rewrites it, statement-level
triggers after INSERT, UPDATE and DELETE on `segment_estimates` copy the summary (NULL once the
estimate is gone); a deleted segment's row goes by its foreign key. So every writer, the
store's ORM code or plain SQL, keeps it current. Latitudes beyond Web Mercator's
(+-85.0511 degrees) are clipped away before the projection (a line at the pole cannot be
projected), so the column is a generic geometry (a clipped line may be a multi-line or empty).

SQLite has no such table: its tiles are drawn in Python (app.store.tiles).

Revision ID: 0007_map_lines
Revises: 0006_aggregation_chunks
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0007_map_lines"
down_revision: str | None = "0006_aggregation_chunks"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Web Mercator's latitude limit (EPSG:3857 / WebMercatorQuad), degrees
_MAX_LAT_DEG = 85.0511287798066

_MERCATOR = f"""
CREATE FUNCTION map_lines_mercator(line geometry) RETURNS geometry
LANGUAGE sql IMMUTABLE STRICT PARALLEL SAFE AS $$
    SELECT CASE
        WHEN ST_YMax(line) <= {_MAX_LAT_DEG} AND ST_YMin(line) >= -{_MAX_LAT_DEG}
            THEN ST_Transform(line, 3857)
        ELSE ST_Transform(ST_ClipByBox2D(line, ST_MakeEnvelope(-180, -{_MAX_LAT_DEG}, 180,
                                                               {_MAX_LAT_DEG}, 4326)), 3857)
    END
$$
"""

# the estimate's summary as the tiles show it (app.store.tiles.PROPERTIES)
_SUMMARY_COLUMNS = "n_devices, n_trips, grade_deg, grade_pct, max_grade_deg"


def _summary(e: str) -> str:
    return (
        f"{e}.n_devices, {e}.n_trips, round({e}.mean_grade_deg::numeric, 3)::float8, "
        f"round((100 * tan(radians({e}.mean_grade_deg)))::numeric, 2)::float8, "
        f"round({e}.max_grade_deg::numeric, 3)::float8"
    )


_FROM_SEGMENTS = f"""
CREATE FUNCTION map_lines_from_segments() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    INSERT INTO map_lines (segment_id, length_m, shown_length_m, geom_3857, {_SUMMARY_COLUMNS})
    SELECT n.segment_id, n.length_m, round(n.length_m::numeric, 1)::float8,
           map_lines_mercator(n.geom), {_summary("e")}
    FROM new_segments n LEFT JOIN segment_estimates e ON e.segment_id = n.segment_id
    ON CONFLICT (segment_id) DO UPDATE
        SET length_m = EXCLUDED.length_m, shown_length_m = EXCLUDED.shown_length_m,
            geom_3857 = EXCLUDED.geom_3857;
    RETURN NULL;
END $$
"""

_SEGMENT_CHANGED = """
CREATE FUNCTION map_lines_segment_changed() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    UPDATE map_lines
    SET length_m = NEW.length_m, shown_length_m = round(NEW.length_m::numeric, 1)::float8,
        geom_3857 = map_lines_mercator(NEW.geom)
    WHERE segment_id = NEW.segment_id;
    RETURN NULL;
END $$
"""

_FROM_ESTIMATES = f"""
CREATE FUNCTION map_lines_from_estimates() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    UPDATE map_lines m SET ({_SUMMARY_COLUMNS}) = ({_summary("n")})
    FROM new_estimates n WHERE m.segment_id = n.segment_id;
    RETURN NULL;
END $$
"""

_ESTIMATES_GONE = f"""
CREATE FUNCTION map_lines_estimates_gone() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    UPDATE map_lines m SET ({_SUMMARY_COLUMNS}) = (NULL, NULL, NULL, NULL, NULL)
    FROM old_estimates o WHERE m.segment_id = o.segment_id;
    RETURN NULL;
END $$
"""

_TRIGGERS = (
    "CREATE TRIGGER map_lines_segments_insert AFTER INSERT ON segments "
    "REFERENCING NEW TABLE AS new_segments FOR EACH STATEMENT "
    "EXECUTE FUNCTION map_lines_from_segments()",
    "CREATE TRIGGER map_lines_segments_update AFTER UPDATE OF geom, length_m ON segments "
    "FOR EACH ROW WHEN (OLD.geom IS DISTINCT FROM NEW.geom "
    "OR OLD.length_m IS DISTINCT FROM NEW.length_m) "
    "EXECUTE FUNCTION map_lines_segment_changed()",
    "CREATE TRIGGER map_lines_estimates_insert AFTER INSERT ON segment_estimates "
    "REFERENCING NEW TABLE AS new_estimates FOR EACH STATEMENT "
    "EXECUTE FUNCTION map_lines_from_estimates()",
    "CREATE TRIGGER map_lines_estimates_update AFTER UPDATE ON segment_estimates "
    "REFERENCING NEW TABLE AS new_estimates FOR EACH STATEMENT "
    "EXECUTE FUNCTION map_lines_from_estimates()",
    "CREATE TRIGGER map_lines_estimates_delete AFTER DELETE ON segment_estimates "
    "REFERENCING OLD TABLE AS old_estimates FOR EACH STATEMENT "
    "EXECUTE FUNCTION map_lines_estimates_gone()",
)


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute(
        """
        CREATE TABLE map_lines (
            segment_id varchar(128) NOT NULL,
            length_m double precision NOT NULL,
            shown_length_m double precision NOT NULL,
            geom_3857 geometry(Geometry, 3857),
            n_devices integer,
            n_trips integer,
            grade_deg double precision,
            grade_pct double precision,
            max_grade_deg double precision,
            CONSTRAINT pk_map_lines PRIMARY KEY (segment_id),
            CONSTRAINT fk_map_lines_segment_id_segments FOREIGN KEY (segment_id)
                REFERENCES segments (segment_id) ON DELETE CASCADE
        )
        """
    )
    op.execute(_MERCATOR)
    for function in (_FROM_SEGMENTS, _SEGMENT_CHANGED, _FROM_ESTIMATES, _ESTIMATES_GONE):
        op.execute(function)
    op.execute(
        f"""
        INSERT INTO map_lines (segment_id, length_m, shown_length_m, geom_3857,
                               {_SUMMARY_COLUMNS})
        SELECT s.segment_id, s.length_m, round(s.length_m::numeric, 1)::float8,
               map_lines_mercator(s.geom), {_summary("e")}
        FROM segments s LEFT JOIN segment_estimates e ON e.segment_id = s.segment_id
        """
    )
    op.execute("CREATE INDEX ix_map_lines_geom_3857 ON map_lines USING gist (geom_3857)")
    # the tiles' order: longest first, ties by id in byte order (as on SQLite)
    op.execute(
        'CREATE INDEX ix_map_lines_length ON map_lines (length_m DESC, segment_id COLLATE "C")'
    )
    for trigger in _TRIGGERS:
        op.execute(trigger)
    op.execute("ANALYZE map_lines")


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, trigger in (
        ("segments", "map_lines_segments_insert"),
        ("segments", "map_lines_segments_update"),
        ("segment_estimates", "map_lines_estimates_insert"),
        ("segment_estimates", "map_lines_estimates_update"),
        ("segment_estimates", "map_lines_estimates_delete"),
    ):
        op.execute(f"DROP TRIGGER {trigger} ON {table}")
    for function in (
        "map_lines_from_segments()",
        "map_lines_segment_changed()",
        "map_lines_from_estimates()",
        "map_lines_estimates_gone()",
    ):
        op.execute(f"DROP FUNCTION {function}")
    op.execute("DROP TABLE map_lines")
    op.execute("DROP FUNCTION map_lines_mercator(geometry)")
