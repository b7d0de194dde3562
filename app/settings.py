"""Configuration of the service: one settings tree, grouped by concern, built at the entry points.

Each group is a small pydantic-settings class that reads its own ``ROADGRADE_*`` environment
variables when it is constructed (`Settings()` builds every group); nothing here is read at
import time. The variable of a field is ``ROADGRADE_`` + the group's prefix + the field name,
upper case (``PushSettings.idle_s`` is ``ROADGRADE_PUSH_IDLE_S``), except where a field names its
variable itself (``WorkerSettings.mode`` is ``ROADGRADE_WORKER``). `Settings.variables()` lists
them all; docs/service.md documents each.

The numeric core never sees this object: it receives plain dataclasses (`EstimationParams`,
`PlausibilityParams`), and where a setting only chooses one of their parameters its default is
read from the dataclass rather than written again here.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.estimation.params import EstimationParams
from app.estimation.plausibility import PlausibilityParams

ENV_PREFIX = "ROADGRADE_"
MIN_OPERATOR_TOKEN_CHARS = 16
_PLACEHOLDER_TOKENS = {"changeme", "change-me", "secret", "operator", "token", "test", "admin"}


def _default_of(params: type[Any], name: str) -> Any:
    """The default of one field of a core parameter dataclass (written once, there)."""
    for f in dataclasses.fields(params):
        if f.name == name:
            return f.default
    raise AttributeError(f"{params.__name__} has no field {name!r}")


def _empty_is_unset(value: Any) -> Any:
    # docker-compose passes `VAR: ${VAR:-}` as an empty string
    if isinstance(value, str) and not value.strip():
        return None
    return value


class _Group(BaseSettings):
    """A group of settings read from ``ROADGRADE_<PREFIX><FIELD>`` variables."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, extra="ignore", frozen=True, populate_by_name=True
    )

    @classmethod
    def variables(cls) -> dict[str, str]:
        """Environment variable -> field name, for every field of the group."""
        prefix = str(cls.model_config.get("env_prefix", ""))
        out = {}
        for name, info in cls.model_fields.items():
            alias = info.validation_alias
            var = alias.upper() if isinstance(alias, str) else f"{prefix}{name}".upper()
            out[var] = name
        return out


class ApiSettings(_Group):
    """Who may administer, how the HTTP API answers reads, logging of `serve`."""

    environment: Literal["development", "production"] = Field(
        default="development",
        description="'production' refuses placeholder operator tokens (shorter than 16 characters "
        "or well-known words such as 'changeme').",
    )
    operator_tokens: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Comma-separated operator bearer tokens."
    )
    max_bbox_deg2: float = Field(
        default=1.0, gt=0, description="Largest bbox area for /v1/segments."
    )
    page_size: int = Field(default=100, ge=1, le=10000, description="Default page of /v1/segments.")
    max_page_size: int = Field(default=1000, ge=1, le=100000, description="Largest page allowed.")
    grade_search_radius_m: float = Field(
        default=30.0, gt=0, description="/v1/grade: largest distance from the point to a segment."
    )
    log_level: str = Field(default="INFO", description="Python logging level.")
    api_threads: int = Field(
        default=40,
        ge=1,
        le=1000,
        description="Synchronous handlers an API process runs at once (AnyIO's thread limiter).",
    )
    read_max_age_s: int = Field(
        default=60,
        ge=0,
        description="Cache-Control max-age of the public segment reads (s); clients and "
        "proxies revalidate with the ETag after it.",
    )

    @field_validator("operator_tokens", mode="before")
    @classmethod
    def _split_tokens(cls, value: Any) -> Any:
        if isinstance(value, str):
            return [t.strip() for t in value.split(",") if t.strip()]
        return value

    @model_validator(mode="after")
    def _no_placeholder_in_production(self) -> ApiSettings:
        if self.environment == "production":
            for token in self.operator_tokens:
                if len(token) < MIN_OPERATOR_TOKEN_CHARS or token.lower() in _PLACEHOLDER_TOKENS:
                    raise ValueError(
                        "ROADGRADE_OPERATOR_TOKENS holds a placeholder or a token shorter than "
                        f"{MIN_OPERATOR_TOKEN_CHARS} characters; generate one with "
                        "`python -c 'import secrets; print(secrets.token_urlsafe(32))'`"
                    )
        return self


class LimitSettings(_Group):
    """Size caps of what clients send (they bound the memory of an upload)."""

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


class RateLimitSettings(_Group):
    """Token buckets of the API (``ROADGRADE_RATE_LIMIT_*``); a rate of 0 means no limit."""

    model_config = SettingsConfigDict(env_prefix=f"{ENV_PREFIX}RATE_LIMIT_")

    uploads_per_min: float = Field(
        default=60.0, ge=0, description="Sustained trip uploads per device token (0: no limit)."
    )
    upload_burst: int = Field(
        default=60, ge=1, description="Uploads a device may send at once before being limited."
    )
    requests_per_min: float = Field(
        default=600.0,
        ge=0,
        description="Sustained requests of any kind per device token (0: no limit).",
    )
    request_burst: int = Field(default=300, ge=1, description="Device requests allowed at once.")
    public_per_min: float = Field(
        default=0.0,
        ge=0,
        description="Sustained public reads per client address (0, the default: no limit).",
    )
    public_burst: int = Field(
        default=600, ge=1, description="Public reads per client address allowed at once."
    )


class StoreSettings(_Group):
    """Where the data lives. Unset database: SQLite in the data dir (the embedded default)."""

    data_dir: Path = Field(default=Path("var"), description="Embedded database and demo files.")
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL, e.g. postgresql+psycopg://user@host/db. "
        "Default: sqlite:///<data_dir>/roadgrade.db.",
    )

    pool_size: int = Field(
        default=40,
        ge=1,
        description="Database connections kept per process (PostgreSQL): the API's thread pool.",
    )
    max_overflow: int = Field(
        default=8, ge=0, description="Connections opened beyond pool_size when all are busy."
    )
    read_pool_size: int = Field(
        default=16,
        ge=1,
        description="Connections of the API's asyncpg pool for the public segment reads "
        "(PostgreSQL; they run on the event loop, beside the pool_size connections).",
    )
    read_statement_cache: int = Field(
        default=100,
        ge=0,
        description="Prepared statements asyncpg keeps per read connection; 0 behind a "
        "connection pooler in transaction mode that does not track prepared statements "
        "(PgBouncer before 1.21).",
    )
    read_memo_mb: float = Field(
        default=64.0,
        ge=0,
        description="Megabytes of public read answers each API process keeps (PostgreSQL; "
        "invalidated through LISTEN/NOTIFY by every change to what they show); 0 turns it "
        "off (needed behind a pooler in transaction mode, where LISTEN does not hold).",
    )
    read_memo_ttl_s: float = Field(
        default=60.0,
        gt=0,
        description="A kept answer's life (s; each lives 50-100 % of it, and past it only as "
        "read_memo_stale_s says), a bound should a notification ever be lost unnoticed; the "
        "default is the answers' own Cache-Control max-age.",
    )
    read_memo_stale_s: float = Field(
        default=60.0,
        ge=0,
        description="How long (s) past its life a kept answer that no change concerned is "
        "still served while it is read again in the background (stale-while-revalidate): a "
        "first read after a quiet while does not wait for the database; 0: never.",
    )

    _unset_empty = field_validator("database_url", mode="before")(_empty_is_unset)

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'roadgrade.db').resolve()}"

    @property
    def engine_options(self) -> dict[str, Any]:
        """Keyword arguments of the engine (the pool of a database server)."""
        if self.is_embedded_database:
            return {}
        return {"pool_size": self.pool_size, "max_overflow": self.max_overflow}

    @property
    def is_embedded_database(self) -> bool:
        return self.resolved_database_url.startswith("sqlite")


class WorkerSettings(_Group):
    """Who runs the background jobs, and the reliability of a task."""

    mode: Literal["auto", "inprocess", "celery", "none"] = Field(
        default="auto",
        validation_alias="roadgrade_worker",
        description="Who processes uploads: 'celery' (needs redis_url), 'inprocess' (a thread "
        "of the API process), 'none' (only enqueue), 'auto' = celery when redis_url is set.",
    )
    redis_url: str | None = Field(
        default=None, description="Celery broker and result backend. Unset: in-process worker."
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
    sweep_age_s: float = Field(
        default=300.0,
        gt=0,
        description="A trip queued this long without being picked up is requeued.",
    )
    inprocess_threads: int = Field(
        default=1, ge=1, le=16, description="Threads of the in-process worker."
    )
    aggregation_chunk_segments: int = Field(
        default=100,
        ge=1,
        description="Segments per chunk of an aggregation: the chunks of one job or of the "
        "dirty segments are tasks that the workers (or the in-process threads) run in parallel.",
    )

    _unset_empty = field_validator("redis_url", mode="before")(_empty_is_unset)

    @model_validator(mode="after")
    def _consistent(self) -> WorkerSettings:
        if self.mode == "celery" and not self.redis_url:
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
    def resolved_mode(self) -> Literal["inprocess", "celery", "none"]:
        if self.mode == "auto":
            return "celery" if self.redis_url else "inprocess"
        return self.mode

    @property
    def resolved_visibility_timeout_s(self) -> int:
        return self.visibility_timeout_s or self.task_time_limit_s + 300


class ScheduleSettings(_Group):
    """Periods of the periodic jobs (app.processing.jobs names which job runs on which)."""

    aggregation_interval_s: float = Field(
        default=60.0, gt=0, description="Period of the aggregation of dirty segments."
    )
    sweep_interval_s: float = Field(
        default=60.0, gt=0, description="Period of the sweeper and of the push finaliser."
    )
    retention_interval_s: float = Field(
        default=3600.0, gt=0, description="Period of the job that deletes expired raw trips."
    )


class PrivacySettings(_Group):
    """What is published and what is kept."""

    min_devices: int = Field(
        default=3, ge=1, description="k-anonymity: publish a segment with this many devices."
    )
    # The service trims more than the core's own default (EstimationParams.trim_m): it is a
    # privacy choice of the operator, not an estimation parameter.
    trim_m: float = Field(default=200.0, ge=0, description="Trip ends that never contribute (m).")
    retention_days: float = Field(default=30.0, gt=0, description="Raw bodies kept this long.")


class PushSettings(_Group):
    """Sensor Logger HTTP Push (``ROADGRADE_PUSH_*``)."""

    model_config = SettingsConfigDict(env_prefix=f"{ENV_PREFIX}PUSH_")

    idle_s: float = Field(
        default=120.0, gt=0, description="A session silent this long becomes a trip."
    )
    max_batch_bytes: int = Field(default=16 << 20, gt=0, description="Cap on one batch (bytes).")
    max_session_bytes: int = Field(
        default=256 << 20,
        gt=0,
        description="A session part holding this much (uncompressed) is closed and the "
        "recording goes on in the next part (a trip of its own).",
    )


class EstimationSettings(_Group):
    """Inputs of the core: the elevation model and a file of estimation parameters."""

    dem: Path | None = Field(default=None, description="GeoTIFF or .hgt file, or a folder of them.")
    params_file: Path | None = Field(
        default=None, description="JSON file of estimation parameters (EstimationParams.from_dict)."
    )

    _unset_empty = field_validator("dem", "params_file", mode="before")(_empty_is_unset)


def _threshold(name: str, description: str, *, le: float | None = None) -> Any:
    """A positive threshold whose default is `PlausibilityParams`'s field `name`."""
    return Field(
        default=_default_of(PlausibilityParams, name), gt=0, le=le, description=description
    )


class PlausibilitySettings(_Group):
    """Thresholds of the data-poisoning checks (``ROADGRADE_PLAUSIBILITY_*``); their defaults
    are `PlausibilityParams`'s."""

    model_config = SettingsConfigDict(env_prefix=f"{ENV_PREFIX}PLAUSIBILITY_")

    max_speed_mps: float = _threshold("max_speed_mps", "Fastest plausible vehicle speed (m/s).")
    max_accel_mps2: float = _threshold(
        "max_accel_mps2", "Largest plausible longitudinal acceleration (m/s^2)."
    )
    max_jerk_mps3: float = _threshold(
        "max_jerk_mps3", "Largest plausible jerk on a 1 s grid (m/s^3)."
    )
    max_flat_fraction: float = _threshold(
        "max_flat_fraction",
        "Largest share of 5 s windows in which an IMU stream may be exactly constant.",
        le=1,
    )
    replay_similarity: float = _threshold(
        "replay_min_similarity",
        "Fingerprint correlation above which a trip replays a stored one.",
        le=1,
    )

    def params(self) -> PlausibilityParams:
        """The core's detectors' thresholds (app.estimation.plausibility)."""
        return PlausibilityParams(
            max_speed_mps=self.max_speed_mps,
            max_accel_mps2=self.max_accel_mps2,
            max_jerk_mps3=self.max_jerk_mps3,
            max_flat_fraction=self.max_flat_fraction,
            replay_min_similarity=self.replay_similarity,
        )


class MapSettings(_Group):
    """What the web map draws under the grades (``ROADGRADE_MAP_*``)."""

    model_config = SettingsConfigDict(env_prefix=f"{ENV_PREFIX}MAP_")

    basemap_style_url: str | None = Field(
        default=None,
        description="URL of a MapLibre style drawn under the grades (streets, labels). Unset, "
        "the default: offline, the road network from the service's own tiles is the basemap. "
        "The map page's Content-Security-Policy then also allows that URL's origin.",
    )

    _unset_empty = field_validator("basemap_style_url", mode="before")(_empty_is_unset)

    @field_validator("basemap_style_url")
    @classmethod
    def _http_url(cls, value: str | None) -> str | None:
        if value is not None and not value.startswith(("http://", "https://")):
            raise ValueError("ROADGRADE_MAP_BASEMAP_STYLE_URL must be an http(s) URL")
        return value


class Settings(BaseModel):
    """All settings of the API, the workers and the operator CLI, one group per concern.

    `Settings()` reads every group from the environment; `Settings.build(min_devices=1, ...)`
    sets some variables by name (``ROADGRADE_`` left out, any case) and reads the rest. With
    nothing set, the service runs on the embedded default: SQLite at ``<data_dir>/roadgrade.db``
    and an in-process worker thread (no broker).
    """

    model_config = ConfigDict(frozen=True)

    api: ApiSettings = Field(default_factory=ApiSettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    rate_limits: RateLimitSettings = Field(default_factory=RateLimitSettings)
    store: StoreSettings = Field(default_factory=StoreSettings)
    worker: WorkerSettings = Field(default_factory=WorkerSettings)
    schedule: ScheduleSettings = Field(default_factory=ScheduleSettings)
    privacy: PrivacySettings = Field(default_factory=PrivacySettings)
    push: PushSettings = Field(default_factory=PushSettings)
    estimation: EstimationSettings = Field(default_factory=EstimationSettings)
    plausibility: PlausibilitySettings = Field(default_factory=PlausibilitySettings)
    map: MapSettings = Field(default_factory=MapSettings)

    @classmethod
    def _group_types(cls) -> dict[str, type[_Group]]:
        types = {}
        for name, info in cls.model_fields.items():
            kind = info.annotation
            assert isinstance(kind, type) and issubclass(kind, _Group), name
            types[name] = kind
        return types

    @classmethod
    def variables(cls) -> dict[str, tuple[str, str]]:
        """Every environment variable -> (group, field)."""
        out: dict[str, tuple[str, str]] = {}
        for group, kind in cls._group_types().items():
            for var, field in kind.variables().items():
                assert var not in out, f"{var} is read by two settings"
                out[var] = (group, field)
        return out

    @classmethod
    def build(cls, values: Mapping[str, Any] | None = None, /, **named: Any) -> Settings:
        """Settings with the named variables set (``min_devices=1`` sets what
        ``ROADGRADE_MIN_DEVICES=1`` would), every other one read from the environment."""
        given = {**(values or {}), **named}
        variables = cls.variables()
        kinds = cls._group_types()
        per_group: dict[str, dict[str, Any]] = {group: {} for group in kinds}
        for name, value in given.items():
            var = name.upper()
            var = var if var.startswith(ENV_PREFIX) else ENV_PREFIX + var
            if var not in variables:
                raise ValueError(f"no setting is read from {var}")
            group, field = variables[var]
            per_group[group][field] = value
        return cls.model_validate(
            {group: kind(**per_group[group]) for group, kind in kinds.items()}
        )

    def estimation_params(self) -> EstimationParams:
        """The core's parameters: the params file (if any) with the privacy trim."""
        params = EstimationParams()
        path = self.estimation.params_file
        if path is not None:
            params = EstimationParams.from_dict(json.loads(path.read_text()))
        return dataclasses.replace(params, trim_m=self.privacy.trim_m)
