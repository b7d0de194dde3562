"""Storage: the only package that speaks SQL.

Repository functions take a `Session` and never commit; the caller owns the unit of work
(`Database.unit_of_work()` in tasks, one session per request in the API).
"""

from app.store.db import Database, make_engine
from app.store.models import Base, JobStatus, TripStatus
from app.store.types import utcnow

__all__ = ["Base", "Database", "JobStatus", "TripStatus", "make_engine", "utcnow"]
