"""Parameters from a config file (TOML or JSON) and `group.name=value` overrides."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from app.estimation.params import EstimationParams


def _parse_value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("inf", "+inf", "infinity"):
        return float("inf")
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text.strip()


def load_params(
    config: str | Path | None = None, overrides: list[str] | None = None
) -> EstimationParams:
    """EstimationParams from defaults, an optional config file, then `group.name=value` pairs.

    Unknown groups or names are an error naming them (a typo must not silently do nothing).
    """
    params = EstimationParams()
    if config is not None:
        p = Path(config)
        text = p.read_text()
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
        if not isinstance(data, dict):
            raise ValueError(f"{p}: the config must be a table of parameter groups")
        params = EstimationParams.from_dict(data)
    if overrides:
        dotted: dict[str, Any] = {}
        for item in overrides:
            key, sep, value = item.partition("=")
            top_level = {"speed_source", "trim_m"}
            if not sep or ("." not in key and key.strip() not in top_level):
                raise ValueError(
                    f"--param {item!r}: expected group.name=value "
                    "(e.g. anchors.acc_thresh_mps2=0.9) or trim_m= / speed_source="
                )
            dotted[key.strip()] = _parse_value(value)
        params = params.with_overrides(dotted)
    return params
