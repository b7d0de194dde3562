"""Settings: environment parsing, embedded defaults, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from app.settings import Settings


def test_defaults_are_the_embedded_service(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for var in ("DATABASE_URL", "REDIS_URL", "DEM", "OPERATOR_TOKENS", "WORKER", "DATA_DIR"):
        monkeypatch.delenv(f"ROADGRADE_{var}", raising=False)
    monkeypatch.chdir(tmp_path)
    s = Settings()
    assert s.resolved_database_url == f"sqlite:///{tmp_path / 'var' / 'roadgrade.db'}"
    assert s.is_embedded_database and s.resolved_worker == "inprocess"
    assert s.min_devices == 3 and s.operator_tokens == []
    assert s.estimation_params().trim_m == 200.0
    assert s.resolved_visibility_timeout_s > s.task_time_limit_s


def test_contract_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADGRADE_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "redis://r:6379/0")
    monkeypatch.setenv("ROADGRADE_DEM", "/dem/tiles")
    monkeypatch.setenv(
        "ROADGRADE_OPERATOR_TOKENS", " first-token-aaaaaaaaaa , second-token-bbbbbbbbb,"
    )
    monkeypatch.setenv("ROADGRADE_TRIM_M", "50")
    monkeypatch.setenv("ROADGRADE_MIN_DEVICES", "5")
    s = Settings()
    assert s.resolved_database_url == "postgresql+psycopg://u@h/db"
    assert s.resolved_worker == "celery" and not s.is_embedded_database
    assert s.dem == Path("/dem/tiles")
    assert s.operator_tokens == ["first-token-aaaaaaaaaa", "second-token-bbbbbbbbb"]
    assert s.estimation_params().trim_m == 50.0 and s.min_devices == 5


def test_empty_values_mean_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADGRADE_DEM", "")
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "")
    s = Settings()
    assert s.dem is None and s.redis_url is None and s.resolved_worker == "inprocess"


@pytest.mark.parametrize("token", ["changeme", "short-token", "admin"])
def test_production_refuses_placeholder_operator_tokens(token: str) -> None:
    with pytest.raises(ValidationError, match="placeholder"):
        Settings(environment="production", operator_tokens=[token])
    # development accepts them (local experiments)
    assert Settings(environment="development", operator_tokens=[token]).operator_tokens == [token]


def test_inconsistent_settings_are_refused() -> None:
    with pytest.raises(ValidationError, match="REDIS_URL"):
        Settings(worker="celery", redis_url=None)
    with pytest.raises(ValidationError, match="VISIBILITY_TIMEOUT"):
        Settings(task_time_limit_s=600, visibility_timeout_s=300)
    with pytest.raises(ValidationError):
        Settings(max_upload_bytes=0)


def test_params_file(tmp_path: Path) -> None:
    f = tmp_path / "params.json"
    f.write_text('{"anchors": {"acc_thresh_mps2": 0.9}}')
    p = Settings(params_file=f, trim_m=10).estimation_params()
    assert p.anchors.acc_thresh_mps2 == 0.9 and p.trim_m == 10
