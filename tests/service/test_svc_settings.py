"""Settings: environment parsing, embedded defaults, refusals, every documented variable."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from app.estimation.plausibility import PlausibilityParams
from app.settings import Settings

PROJECT_ROOT = Path(__file__).resolve().parents[2]

# A valid value other than the default for every variable, and where it must show.
NON_DEFAULTS: dict[str, tuple[str, Any]] = {
    "ROADGRADE_ENVIRONMENT": ("production", "api.environment"),
    "ROADGRADE_OPERATOR_TOKENS": ("a-long-operator-token-1,b-long-operator-token-2", None),
    "ROADGRADE_MAX_BBOX_DEG2": ("0.5", "api.max_bbox_deg2"),
    "ROADGRADE_PAGE_SIZE": ("7", "api.page_size"),
    "ROADGRADE_MAX_PAGE_SIZE": ("70", "api.max_page_size"),
    "ROADGRADE_GRADE_SEARCH_RADIUS_M": ("12.5", "api.grade_search_radius_m"),
    "ROADGRADE_LOG_LEVEL": ("DEBUG", "api.log_level"),
    "ROADGRADE_MAX_UPLOAD_BYTES": ("1000", "limits.max_upload_bytes"),
    "ROADGRADE_MAX_DECOMPRESSED_BYTES": ("2000", "limits.max_decompressed_bytes"),
    "ROADGRADE_MAX_CONCURRENT_DECODES": ("5", "limits.max_concurrent_decodes"),
    "ROADGRADE_MAX_ROADS_BYTES": ("3000", "limits.max_roads_bytes"),
    "ROADGRADE_RATE_LIMIT_UPLOADS_PER_MIN": ("6", "rate_limits.uploads_per_min"),
    "ROADGRADE_RATE_LIMIT_UPLOAD_BURST": ("7", "rate_limits.upload_burst"),
    "ROADGRADE_RATE_LIMIT_REQUESTS_PER_MIN": ("8", "rate_limits.requests_per_min"),
    "ROADGRADE_RATE_LIMIT_REQUEST_BURST": ("9", "rate_limits.request_burst"),
    "ROADGRADE_RATE_LIMIT_PUBLIC_PER_MIN": ("10", "rate_limits.public_per_min"),
    "ROADGRADE_RATE_LIMIT_PUBLIC_BURST": ("11", "rate_limits.public_burst"),
    "ROADGRADE_DATA_DIR": ("/srv/roadgrade", "store.data_dir"),
    "ROADGRADE_DATABASE_URL": ("postgresql+psycopg://u@h/db", "store.resolved_database_url"),
    "ROADGRADE_WORKER": ("none", "worker.resolved_mode"),
    "ROADGRADE_REDIS_URL": ("redis://r:6379/0", "worker.redis_url"),
    "ROADGRADE_TASK_TIME_LIMIT_S": ("100", "worker.task_time_limit_s"),
    "ROADGRADE_VISIBILITY_TIMEOUT_S": ("150", "worker.resolved_visibility_timeout_s"),
    "ROADGRADE_MAX_ATTEMPTS": ("2", "worker.max_attempts"),
    "ROADGRADE_SWEEP_AGE_S": ("30", "worker.sweep_age_s"),
    "ROADGRADE_INPROCESS_THREADS": ("3", "worker.inprocess_threads"),
    "ROADGRADE_AGGREGATION_CHUNK_SEGMENTS": ("7", "worker.aggregation_chunk_segments"),
    "ROADGRADE_AGGREGATION_INTERVAL_S": ("5", "schedule.aggregation_interval_s"),
    "ROADGRADE_SWEEP_INTERVAL_S": ("6", "schedule.sweep_interval_s"),
    "ROADGRADE_RETENTION_INTERVAL_S": ("7", "schedule.retention_interval_s"),
    "ROADGRADE_MIN_DEVICES": ("5", "privacy.min_devices"),
    "ROADGRADE_TRIM_M": ("50", "privacy.trim_m"),
    "ROADGRADE_RETENTION_DAYS": ("3", "privacy.retention_days"),
    "ROADGRADE_PUSH_IDLE_S": ("12", "push.idle_s"),
    "ROADGRADE_PUSH_MAX_BATCH_BYTES": ("1234", "push.max_batch_bytes"),
    "ROADGRADE_PUSH_MAX_SESSION_BYTES": ("4321", "push.max_session_bytes"),
    "ROADGRADE_DEM": ("/dem/tiles", "estimation.dem"),
    "ROADGRADE_PARAMS_FILE": ("/etc/params.json", "estimation.params_file"),
    "ROADGRADE_POOL_SIZE": ("12", "store.pool_size"),
    "ROADGRADE_MAX_OVERFLOW": ("3", "store.max_overflow"),
    "ROADGRADE_READ_POOL_SIZE": ("6", "store.read_pool_size"),
    "ROADGRADE_READ_STATEMENT_CACHE": ("0", "store.read_statement_cache"),
    "ROADGRADE_READ_MEMO_MB": ("8.5", "store.read_memo_mb"),
    "ROADGRADE_READ_MEMO_TTL_S": ("12", "store.read_memo_ttl_s"),
    "ROADGRADE_READ_MEMO_STALE_S": ("7", "store.read_memo_stale_s"),
    "ROADGRADE_READ_MAX_AGE_S": ("5", "api.read_max_age_s"),
    "ROADGRADE_API_THREADS": ("6", "api.api_threads"),
    "ROADGRADE_PLAUSIBILITY_MAX_SPEED_MPS": ("40", "plausibility.max_speed_mps"),
    "ROADGRADE_PLAUSIBILITY_MAX_ACCEL_MPS2": ("9", "plausibility.max_accel_mps2"),
    "ROADGRADE_PLAUSIBILITY_MAX_JERK_MPS3": ("20", "plausibility.max_jerk_mps3"),
    "ROADGRADE_PLAUSIBILITY_MAX_FLAT_FRACTION": ("0.25", "plausibility.max_flat_fraction"),
    "ROADGRADE_PLAUSIBILITY_REPLAY_SIMILARITY": ("0.8", "plausibility.replay_similarity"),
    "ROADGRADE_MAP_BASEMAP_STYLE_URL": (
        "https://maps.example.org/style.json",
        "map.basemap_style_url",
    ),
}


def documented_variables() -> set[str]:
    """The variables of the settings table in docs/service.md (one row each)."""
    text = (PROJECT_ROOT / "docs" / "service.md").read_text()
    table = text[text.index("## Settings") : text.index("## Operations")]
    names: set[str] = set()
    for line in table.splitlines():
        if line.startswith("| `ROADGRADE_"):
            names.update(re.findall(r"`(ROADGRADE_[A-Z0-9_]+)`", line.split("|")[1]))
    return names


def attribute(settings: Settings, path: str) -> Any:
    value: Any = settings
    for part in path.split("."):
        value = getattr(value, part)
    return value


def clear_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in Settings.variables():
        monkeypatch.delenv(var, raising=False)


def test_every_documented_variable_is_read_and_takes_effect(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    documented = documented_variables()
    assert documented == set(Settings.variables()) == set(NON_DEFAULTS)
    clear_environment(monkeypatch)
    default = Settings()
    for var, (value, path) in NON_DEFAULTS.items():
        if path is None:
            continue
        assert str(attribute(default, path)) != value, var
    for var, (value, _) in NON_DEFAULTS.items():
        monkeypatch.setenv(var, value)
    s = Settings()
    for var, (value, path) in NON_DEFAULTS.items():
        if path is not None:
            got = attribute(s, path)
            assert str(got) == value or got == type(got)(value), (var, got)
    assert s.api.operator_tokens == ["a-long-operator-token-1", "b-long-operator-token-2"]
    # the same names set a value in code (Settings.build), with or without the prefix
    built = Settings.build({"ROADGRADE_MIN_DEVICES": 4}, trim_m=10, push_idle_s=1)
    assert (built.privacy.min_devices, built.privacy.trim_m, built.push.idle_s) == (4, 10, 1)
    with pytest.raises(ValueError, match="ROADGRADE_NO_SUCH_SETTING"):
        Settings.build(no_such_setting=1)


def test_defaults_are_the_embedded_service(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    clear_environment(monkeypatch)
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert s.store.resolved_database_url == f"sqlite:///{tmp_path / 'var' / 'roadgrade.db'}"
    assert s.store.is_embedded_database and s.worker.resolved_mode == "inprocess"
    assert s.privacy.min_devices == 3 and s.api.operator_tokens == []
    assert s.estimation_params().trim_m == 200.0
    assert s.worker.resolved_visibility_timeout_s > s.worker.task_time_limit_s
    # the plausibility defaults are the core's own
    assert s.plausibility.params() == PlausibilityParams()


def test_contract_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADGRADE_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "redis://r:6379/0")
    monkeypatch.setenv("ROADGRADE_DEM", "/dem/tiles")
    monkeypatch.setenv(
        "ROADGRADE_OPERATOR_TOKENS", " first-token-aaaaaaaaaa , second-token-bbbbbbbbb,"
    )
    monkeypatch.setenv("ROADGRADE_TRIM_M", "50")
    monkeypatch.setenv("ROADGRADE_MIN_DEVICES", "5")
    monkeypatch.delenv("ROADGRADE_WORKER", raising=False)
    s = Settings()
    assert s.store.resolved_database_url == "postgresql+psycopg://u@h/db"
    assert s.worker.resolved_mode == "celery" and not s.store.is_embedded_database
    assert s.estimation.dem == Path("/dem/tiles")
    assert s.api.operator_tokens == ["first-token-aaaaaaaaaa", "second-token-bbbbbbbbb"]
    assert s.estimation_params().trim_m == 50.0 and s.privacy.min_devices == 5


def test_empty_values_mean_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADGRADE_DEM", "")
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "")
    monkeypatch.setenv("ROADGRADE_DATABASE_URL", " ")
    monkeypatch.delenv("ROADGRADE_WORKER", raising=False)
    s = Settings()
    assert s.estimation.dem is None and s.worker.redis_url is None
    assert s.store.database_url is None and s.worker.resolved_mode == "inprocess"


@pytest.mark.parametrize("token", ["changeme", "short-token", "admin"])
def test_production_refuses_placeholder_operator_tokens(token: str) -> None:
    with pytest.raises(ValidationError, match="placeholder"):
        Settings.build(environment="production", operator_tokens=[token])
    # development accepts them (local experiments)
    dev = Settings.build(environment="development", operator_tokens=[token])
    assert dev.api.operator_tokens == [token]


def test_inconsistent_settings_are_refused() -> None:
    with pytest.raises(ValidationError, match="REDIS_URL"):
        Settings.build(worker="celery", redis_url=None)
    with pytest.raises(ValidationError, match="VISIBILITY_TIMEOUT"):
        Settings.build(task_time_limit_s=600, visibility_timeout_s=300)
    with pytest.raises(ValidationError):
        Settings.build(max_upload_bytes=0)


def test_params_file(tmp_path: Path) -> None:
    f = tmp_path / "params.json"
    f.write_text('{"anchors": {"acc_thresh_mps2": 0.9}}')
    p = Settings.build(params_file=f, trim_m=10).estimation_params()
    assert p.anchors.acc_thresh_mps2 == 0.9 and p.trim_m == 10
