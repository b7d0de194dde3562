"""Orchestration shared by the Celery tasks and the in-process worker.

Load from the store, call the numeric core, write to the store: `trips.process_trip`,
`aggregation.aggregate_dirty` / `aggregation.run_job`, `sweep.sweep`, `roads.import_roads`.
"""
