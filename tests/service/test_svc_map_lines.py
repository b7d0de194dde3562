"""PostGIS: `map_lines` (migration 0007), what the vector tiles draw of each segment, follows
every write to segments and estimates through its triggers, whoever writes (the API's road
import, the store's `save_estimate` / `delete_estimate`, plain SQL); and the tiles drawn from
it keep the zoom's cap by exact length, ties by id, at every zoom whichever index PostgreSQL
reads it by.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import mapbox_vector_tile
import numpy as np
import pytest
import sqlalchemy as sa

from app.store import Database, utcnow
from app.store import segments as store_segments

from .conftest import LiveServer
from .helpers import constant_estimate, import_grid, publish_constant_grades

pytestmark = pytest.mark.postgis

_LINES = sa.text(
    "SELECT m.segment_id, m.length_m, m.shown_length_m, m.n_devices, m.n_trips, m.grade_deg, "
    "m.grade_pct, m.max_grade_deg, ST_SRID(m.geom_3857) AS srid, "
    "ST_Equals(m.geom_3857, ST_Transform(s.geom, 3857)) AS projected, "
    "s.length_m AS segment_length_m "
    "FROM map_lines m JOIN segments s ON s.segment_id = m.segment_id ORDER BY m.segment_id"
)


def map_lines(url: str) -> dict[str, Any]:
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        rows = {r.segment_id: r for r in conn.execute(_LINES)}
        n_segments = conn.execute(sa.text("SELECT count(*) FROM segments")).scalar()
    engine.dispose()
    assert len(rows) == n_segments  # one line per segment, never more
    return rows


def test_map_lines_follow_imports_estimates_and_their_deletion(
    server_factory: Callable[..., LiveServer], pg_clean_url: str
) -> None:
    srv = server_factory(pg_clean_url, min_devices=3)
    ids = import_grid(srv, 4)
    lines = map_lines(pg_clean_url)
    assert set(lines) == set(ids)
    for line in lines.values():  # a road import: the lines, no estimate yet
        assert line.srid == 3857 and line.projected
        assert line.length_m == line.segment_length_m
        assert line.shown_length_m == round(line.segment_length_m, 1)
        assert line.n_devices is None and line.grade_deg is None and line.grade_pct is None

    grades = {seg_id: 0.25 + k for k, seg_id in enumerate(ids)}
    publish_constant_grades(pg_clean_url, grades, hidden={ids[0]})
    lines = map_lines(pg_clean_url)
    for seg_id, grade in grades.items():  # the estimates' summary, rounded as tiles show it
        line = lines[seg_id]
        assert line.n_devices == (2 if seg_id == ids[0] else 4) and line.n_trips == 5
        assert line.grade_deg == pytest.approx(round(grade, 3), abs=1e-9)
        assert line.grade_pct == pytest.approx(100 * math.tan(math.radians(grade)), abs=0.005)
        assert line.max_grade_deg == pytest.approx(round(grade, 3), abs=1e-9)

    db = Database(pg_clean_url)
    try:
        with db.unit_of_work() as s:  # an estimate rewritten, one deleted
            seg = store_segments.get(s, ids[1])
            assert seg is not None
            est = constant_estimate(ids[1], seg.length_m, -4.5)
            store_segments.save_estimate(s, est, n_devices=7, version="v", digest="e", now=utcnow())
            store_segments.delete_estimate(s, ids[2])
    finally:
        db.dispose()
    lines = map_lines(pg_clean_url)
    assert lines[ids[1]].n_devices == 7 and lines[ids[1]].grade_deg == pytest.approx(-4.5)
    assert lines[ids[2]].n_devices is None and lines[ids[2]].grade_deg is None
    assert lines[ids[2]].max_grade_deg is None and lines[ids[2]].n_trips is None


def test_map_lines_follow_plain_sql_moves_and_deletes_and_clip_the_poles(
    server_factory: Callable[..., LiveServer], pg_clean_url: str
) -> None:
    srv = server_factory(pg_clean_url, min_devices=3)
    ids = import_grid(srv, 3)
    engine = sa.create_engine(pg_clean_url)
    try:
        with engine.begin() as conn:
            conn.execute(  # a segment moved (its line and length), another deleted
                sa.text(
                    "UPDATE segments SET geom = ST_SetSRID(ST_MakeLine(ST_MakePoint(8, 44), "
                    "ST_MakePoint(8.01, 44)), 4326), length_m = 800.5 WHERE segment_id = :id"
                ),
                {"id": ids[0]},
            )
            conn.execute(sa.text("DELETE FROM segments WHERE segment_id = :id"), {"id": ids[1]})
            conn.execute(  # the dirty flags the aggregation writes leave the lines alone
                sa.text("UPDATE segments SET dirty = true WHERE segment_id = :id"), {"id": ids[2]}
            )
            import_id = conn.execute(sa.text("SELECT min(import_id) FROM road_imports")).scalar()
            conn.execute(  # a line reaching the pole: no error, the part Mercator can draw
                sa.text(
                    "INSERT INTO segments (segment_id, road_id, length_m, oneway, properties, "
                    "geom, min_lon, min_lat, max_lon, max_lat, import_id, dirty, dirty_gen, "
                    "clean_gen, updated_at) VALUES ('polar', 'p', 1000000, 0, '{}', "
                    "ST_SetSRID(ST_MakeLine(ST_MakePoint(0, 80), ST_MakePoint(0, 90)), 4326), "
                    "0, 80, 0, 90, :imp, false, 0, 0, now())"
                ),
                {"imp": import_id},
            )
            moved = conn.execute(
                sa.text(
                    "SELECT ST_Equals(geom_3857, ST_Transform(ST_SetSRID(ST_MakeLine("
                    "ST_MakePoint(8, 44), ST_MakePoint(8.01, 44)), 4326), 3857)), length_m, "
                    "shown_length_m FROM map_lines WHERE segment_id = :id"
                ),
                {"id": ids[0]},
            ).one()
            polar_top_m = conn.execute(
                sa.text("SELECT ST_YMax(geom_3857) FROM map_lines WHERE segment_id = 'polar'")
            ).scalar()
            gone = conn.execute(
                sa.text("SELECT count(*) FROM map_lines WHERE segment_id = :id"), {"id": ids[1]}
            ).scalar()
    finally:
        engine.dispose()
    assert tuple(moved) == (True, 800.5, 800.5)
    assert gone == 0
    assert polar_top_m == pytest.approx(20037508.34, rel=1e-6)  # Web Mercator's edge
    assert set(map_lines(pg_clean_url)) == (set(ids) - {ids[1]}) | {"polar"}


def lonlat_to_tile(lon: float, lat: float, z: int) -> tuple[int, int]:
    n = 2**z
    x = (lon + 180.0) / 360.0 * n
    y = (1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * n
    return int(x), int(y)


@pytest.mark.parametrize("scan", ["gist", "length"])
def test_a_capped_tile_keeps_the_longest_lines_ties_by_id_whichever_index_is_read(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    monkeypatch: pytest.MonkeyPatch,
    scan: str,
) -> None:
    from app.store import tiles as store_tiles

    srv = server_factory(pg_clean_url, min_devices=3)
    ids = import_grid(srv, 6)
    publish_constant_grades(pg_clean_url, dict.fromkeys(ids, 1.0), hidden=set(ids[::3]))
    budget = store_tiles.TileBudget(max_features=7, simplify_units=0.0)
    monkeypatch.setattr(store_tiles, "tile_budget", lambda z: budget)
    # the planner's choice, forced either way for this test: the same tile both ways
    off = "enable_indexscan" if scan == "gist" else "enable_bitmapscan"
    engine = sa.create_engine(pg_clean_url)
    with engine.begin() as conn:
        dbname = conn.execute(sa.text("SELECT current_database()")).scalar()
        conn.execute(sa.text(f'ALTER DATABASE "{dbname}" SET {off} = off'))
    try:
        srv2 = server_factory(pg_clean_url, min_devices=3)  # new connections see the setting
        x, y = lonlat_to_tile(7.4025, 43.7025, 12)
        with srv2.client() as c:
            tile = mapbox_vector_tile.decode(c.get(f"/v1/tiles/12/{x}/{y}.mvt").content)
    finally:
        with engine.begin() as conn:
            conn.execute(sa.text(f'ALTER DATABASE "{dbname}" RESET {off}'))
        engine.dispose()
    db = Database(pg_clean_url)
    with db.unit_of_work(write=False) as s:
        lengths = {i: store_segments.get(s, i).length_m for i in ids}  # type: ignore[union-attr]
    db.dispose()
    published = [i for i in ids if i not in set(ids[::3])]

    def longest(chosen: list[str]) -> list[str]:  # exact length, ties by id in byte order
        return sorted(chosen, key=lambda i: (-lengths[i], i.encode()))[:7]

    got = [f["properties"]["segment_id"] for f in tile["segments"]["features"]]
    assert sorted(got) == sorted(longest(published))
    assert len(tile["roads"]["features"]) == 7
    shown = np.array([f["properties"]["length_m"] for f in tile["segments"]["features"]])
    assert shown == pytest.approx([round(lengths[i], 1) for i in got], abs=1e-9)
