"""Orchestration shared by the Celery tasks and the in-process worker.

Every background job is an entry of the job table (`jobs.job_table`); a stored trip's life is
the trip manager's (`trip_manager.TripManager`). Load from the store, call the numeric core,
write to the store: `trips.process_stored_trip`, `aggregation.aggregate_dirty` /
`aggregation.run_job`, `sweep.sweep`, `roads.import_roads`.
"""
