"""Configuration of the service: one pydantic-settings object, built at the entry points only.

Every field is read from an environment variable named ``ROADGRADE_<FIELD>`` (upper case); the
numeric core never sees this object, it receives plain `EstimationParams` built by
`Settings.estimation_params()`. See docs/service.md for the table of settings.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.estimation.params import EstimationParams
from app.estimation.plausibility import PlausibilityParams

MIN_OPERATOR_TOKEN_CHARS = 16
_PLACEHOLDER_TOKENS = {"changeme", "change-me", "secret", "operator", "token", "test", "admin"}


class Settings(BaseSettings):
    """All settings of the API, the workers and the operator CLI.

    With nothing set, the service runs on the embedded default: SQLite at
    ``<data_dir>/roadgrade.db`` and an in-process worker thread (no broker).
    """

    model_config = SettingsConfigDict(env_prefix="ROADGRADE_", extra="ignore")

    environment: Literal["development", "production"] = Field(
        default="development",
        description="'production' refuses placeholder operator tokens (shorter than 16 characters "
        "or well-known words such as 'changeme').",
    )
    data_dir: Path = Field(default=Path("var"), description="Embedded database and demo files.")
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL, e.g. postgresql+psycopg://user@host/db. "
        "Default: sqlite:///<data_dir>/roadgrade.db.",
    )
    redis_url: str | None = Field(
        default=None, description="Celery broker and result backend. Unset: in-process worker."
    )
    worker: Literal["auto", "inprocess", "celery", "none"] = Field(
        default="auto",
        description="Who processes uploads: 'celery' (needs redis_url), 'inprocess' (a thread "
        "of the API process), 'none' (only enqueue), 'auto' = celery when redis_url is set.",
    )
    dem: Path | None = Field(default=None, description="GeoTIFF or .hgt file, or a folder of them.")
    params_file: Path | None = Field(
        default=None, description="JSON file of estimation parameters (EstimationParams.from_dict)."
    )
    operator_tokens: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Comma-separated operator bearer tokens."
    )

    max_upload_bytes: int = Field(
        default=64 << 20, gt=0, description="Cap on the request body (bytes)."
    )
    max_decompressed_bytes: int = Field(
        default=256 << 20,
        gt=0,
        description="Cap on a trip after gzip decompression (bytes); ~4 h at 200 Hz. Parsing "
        "holds about 16x this in memory, so it also bounds an upload's memory.",
    )
    max_concurrent_decodes: int = Field(
        default=2,
        ge=1,
        description="Uploads decoded and validated at once per API process (memory bound); "
        "the others wait their turn.",
    )
    max_roads_bytes: int = Field(
        default=256 << 20, gt=0, description="Cap on a road network upload."
    )
    max_bbox_deg2: float = Field(
        default=1.0, gt=0, description="Largest bbox area for /v1/segments."
    )
    page_size: int = Field(default=100, ge=1, le=10000, description="Default page of /v1/segments.")
    max_page_size: int = Field(default=1000, ge=1, le=100000, description="Largest page allowed.")
    grade_search_radius_m: float = Field(
        default=30.0, gt=0, description="/v1/grade: largest distance from the point to a segment."
    )

    min_devices: int = Field(
        default=3,
        ge=1,
        description="k-anonymity: publish a segment only when this many devices contributed to it.",
    )
    trim_m: float = Field(
        default=200.0, ge=0, description="The first and last metres of a trip never contribute."
    )

    aggregation_interval_s: float = Field(
        default=60.0, gt=0, description="Period of the aggregation of dirty segments."
    )
    sweep_interval_s: float = Field(default=60.0, gt=0, description="Period of the sweeper.")
    sweep_age_s: float = Field(
        default=300.0,
        gt=0,
        description="A trip queued this long without being picked up is requeued.",
    )
    task_time_limit_s: int = Field(
        default=900, ge=10, description="Hard time limit of one task; a claimed trip's lease."
    )
    visibility_timeout_s: int | None = Field(
        default=None,
        description="Redis visibility timeout; must exceed task_time_limit_s "
        "(default: task_time_limit_s + 300).",
    )
    max_attempts: int = Field(
        default=5, ge=1, description="A trip whose processing failed this often is rejected."
    )
    inprocess_threads: int = Field(
        default=1, ge=1, le=16, description="Threads of the in-process worker."
    )
    log_level: str = Field(default="INFO", description="Python logging level.")

    # --- hardening: rate limits, retention, plausibility ----------------------------------
    rate_limit_uploads_per_min: float = Field(
        default=60.0, ge=0, description="Sustained trip uploads per device token (0: no limit)."
    )
    rate_limit_upload_burst: int = Field(
        default=60, ge=1, description="Uploads a device may send at once before being limited."
    )
    rate_limit_requests_per_min: float = Field(
        default=600.0,
        ge=0,
        description="Sustained requests of any kind per device token (0: no limit).",
    )
    rate_limit_request_burst: int = Field(
        default=300, ge=1, description="Device requests allowed at once."
    )
    rate_limit_public_per_min: float = Field(
        default=0.0,
        ge=0,
        description="Sustained public reads per client address (0, the default: no limit).",
    )
    rate_limit_public_burst: int = Field(
        default=600, ge=1, description="Public reads per client address allowed at once."
    )
    retention_days: float = Field(
        default=30.0, gt=0, description="Raw trip bodies older than this are deleted."
    )
    retention_interval_s: float = Field(
        default=3600.0, gt=0, description="Period of the job that deletes expired raw trips."
    )
    plausibility_max_speed_mps: float = Field(
        default=70.0, gt=0, description="Fastest plausible vehicle speed (m/s)."
    )
    plausibility_max_accel_mps2: float = Field(
        default=15.0, gt=0, description="Largest plausible longitudinal acceleration (m/s^2)."
    )
    plausibility_max_jerk_mps3: float = Field(
        default=40.0, gt=0, description="Largest plausible jerk on a 1 s grid (m/s^3)."
    )
    plausibility_max_flat_fraction: float = Field(
        default=0.5,
        gt=0,
        le=1,
        description="Largest share of 5 s windows in which an IMU stream may be exactly constant.",
    )
    plausibility_replay_similarity: float = Field(
        default=0.6,
        gt=0,
        le=1,
        description="Fingerprint correlation above which a trip replays a stored one.",
    )

    push_idle_s: float = Field(
        default=120.0,
        gt=0,
        description="Sensor Logger HTTP Push: a session silent this long becomes a trip.",
    )
    push_max_batch_bytes: int = Field(
        default=16 << 20, gt=0, description="Sensor Logger HTTP Push: cap on one batch (bytes)."
    )
    push_max_session_bytes: int = Field(
        default=256 << 20,
        gt=0,
        description="Sensor Logger HTTP Push: a session part holding this much (uncompressed) "
        "is closed and the recording goes on in the next part (a trip of its own).",
    )

    @field_validator("database_url", "redis_url", "dem", "params_file", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: Any) -> Any:
        # docker-compose passes `VAR: ${VAR:-}` as an empty string
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @field_validator("operator_tokens", mode="before")
    @classmethod
    def _split_tokens(cls, value: Any) -> Any:
        if isinstance(value, str):
            return [t.strip() for t in value.split(",") if t.strip()]
        return value

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.environment == "production":
            for token in self.operator_tokens:
                if len(token) < MIN_OPERATOR_TOKEN_CHARS or token.lower() in _PLACEHOLDER_TOKENS:
                    raise ValueError(
                        "ROADGRADE_OPERATOR_TOKENS holds a placeholder or a token shorter than "
                        f"{MIN_OPERATOR_TOKEN_CHARS} characters; generate one with "
                        "`python -c 'import secrets; print(secrets.token_urlsafe(32))'`"
                    )
        if self.worker == "celery" and not self.redis_url:
            raise ValueError("ROADGRADE_WORKER=celery needs ROADGRADE_REDIS_URL")
        if self.visibility_timeout_s is not None and (
            self.visibility_timeout_s <= self.task_time_limit_s
        ):
            raise ValueError(
                "ROADGRADE_VISIBILITY_TIMEOUT_S must exceed ROADGRADE_TASK_TIME_LIMIT_S, or Redis "
                "redelivers tasks that are still running"
            )
        return self

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'roadgrade.db').resolve()}"

    @property
    def is_embedded_database(self) -> bool:
        return self.resolved_database_url.startswith("sqlite")

    @property
    def resolved_worker(self) -> Literal["inprocess", "celery", "none"]:
        if self.worker == "auto":
            return "celery" if self.redis_url else "inprocess"
        return self.worker

    @property
    def resolved_visibility_timeout_s(self) -> int:
        return self.visibility_timeout_s or self.task_time_limit_s + 300

    def estimation_params(self) -> EstimationParams:
        """The core's parameters: the params file (if any) with trim_m from the settings."""
        params = EstimationParams()
        if self.params_file is not None:
            data = json.loads(self.params_file.read_text())
            params = EstimationParams.from_dict(data)
        return replace(params, trim_m=self.trim_m)

    def plausibility_params(self) -> PlausibilityParams:
        """The core's detectors' thresholds (app.estimation.plausibility)."""
        return PlausibilityParams(
            max_speed_mps=self.plausibility_max_speed_mps,
            max_accel_mps2=self.plausibility_max_accel_mps2,
            max_jerk_mps3=self.plausibility_max_jerk_mps3,
            max_flat_fraction=self.plausibility_max_flat_fraction,
            replay_min_similarity=self.plausibility_replay_similarity,
        )
