"""Task names: the API and the sweeper enqueue by name, the workers register these names."""

PROCESS_TRIP = "roadgrade.process_trip"
AGGREGATE_SEGMENTS = "roadgrade.aggregate_segments"
AGGREGATE_DIRTY = "roadgrade.aggregate_dirty"
SWEEP = "roadgrade.sweep"

ALL_TASKS = (PROCESS_TRIP, AGGREGATE_SEGMENTS, AGGREGATE_DIRTY, SWEEP)
