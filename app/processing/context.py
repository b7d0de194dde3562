"""What the orchestration needs at run time: the database, plain parameters, cached inputs.

Built once per process at an entry point (API lifespan, Celery worker, CLI) from `Settings`;
the numeric core only ever receives the plain `EstimationParams` held here.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.estimation.params import EstimationParams
from app.estimation.plausibility import PlausibilityParams
from app.settings import Settings
from app.store import Database
from app.store import segments as store_segments
from app.trips.parse import TripLimits

if TYPE_CHECKING:
    from app.roads import RoadNetwork

log = logging.getLogger(__name__)

# Leases outlive the hard time limit by this much, so a live task never loses its lease.
LEASE_MARGIN_S = 5.0


@dataclass(frozen=True)
class ProcessingConfig:
    """Plain values the orchestration needs, taken from `Settings` by `from_settings` (the
    defaults are the settings', written there only)."""

    params: EstimationParams
    trip_limits: TripLimits
    plausibility: PlausibilityParams
    dem_path: Path | None
    min_devices: int
    lease_s: float
    max_attempts: int
    sweep_age_s: float
    retention_days: float
    chunk_segments: int = 100  # segments per aggregation chunk task

    @classmethod
    def from_settings(cls, settings: Settings) -> ProcessingConfig:
        return cls(
            params=settings.estimation_params(),
            trip_limits=TripLimits(max_decompressed_bytes=settings.limits.max_decompressed_bytes),
            plausibility=settings.plausibility.params(),
            dem_path=settings.estimation.dem,
            min_devices=settings.privacy.min_devices,
            lease_s=settings.worker.task_time_limit_s + LEASE_MARGIN_S,
            max_attempts=settings.worker.max_attempts,
            sweep_age_s=settings.worker.sweep_age_s,
            retention_days=settings.privacy.retention_days,
            chunk_segments=settings.worker.aggregation_chunk_segments,
        )

    @cached_property
    def params_fingerprint(self) -> str:
        """Changes with any estimation parameter (part of the aggregation's input digest)."""
        return fingerprint(self.params)


def fingerprint(params: EstimationParams) -> str:
    """Changes when any parameter changes (part of the aggregation's input digest)."""
    blob = json.dumps(params.to_dict(), sort_keys=True, default=str).encode("utf-8")
    return hashlib.sha256(blob).hexdigest()[:16]


class ProcessingContext:
    """The database plus the road network and DEM, loaded lazily and cached per process."""

    def __init__(self, db: Database, config: ProcessingConfig) -> None:
        self.db = db
        self.config = config
        self._lock = threading.Lock()
        self._network: tuple[int | None, RoadNetwork | None] | None = None
        self._dem: Any = None
        self._dem_loaded = False

    @classmethod
    def from_settings(cls, settings: Settings, db: Database | None = None) -> ProcessingContext:
        return cls(
            db or Database(settings.store.resolved_database_url, **settings.store.engine_options),
            ProcessingConfig.from_settings(settings),
        )

    @property
    def params(self) -> EstimationParams:
        return self.config.params

    def network(self) -> RoadNetwork | None:
        """The stored road network, rebuilt only when a new import changed it."""
        with self.db.unit_of_work(write=False) as session:
            revision = store_segments.network_revision(session)
            cached = self._network
            if cached is not None and cached[0] == revision:
                return cached[1]
            with self._lock:
                cached = self._network
                if cached is not None and cached[0] == revision:
                    return cached[1]
                network = None
                if revision is not None:
                    from app.roads import RoadNetwork

                    rows = list(store_segments.network_rows(session))
                    network = RoadNetwork.from_segments(rows) if rows else None
                    log.info("road network revision %s loaded: %d segments", revision, len(rows))
                self._network = (revision, network)
                return network

    def dem(self) -> Any:
        """The elevation model (ROADGRADE_DEM), opened once; None when not configured."""
        if self._dem_loaded:
            return self._dem
        with self._lock:
            if not self._dem_loaded:
                if self.config.dem_path is not None:
                    from app.elevation import open_dem

                    self._dem = open_dem(self.config.dem_path)
                    log.info("elevation model opened: %s", self.config.dem_path)
                self._dem_loaded = True
        return self._dem

    def close(self) -> None:
        self.db.dispose()
