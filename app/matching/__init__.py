"""HMM map matching of GNSS fixes, refined per IMU sample by the odometer.

`match_trip` is the entry point; see `app.matching.matcher` for the steps and
`app.matching.hmm` for the transition model; `MatchParams` are its parameters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.matching.params import MatchParams
from app.matching.result import MatchedPass, MatchingError, MatchResult

if TYPE_CHECKING:
    from app.matching.matcher import match_trip

__all__ = ["MatchParams", "MatchResult", "MatchedPass", "MatchingError", "match_trip"]


def __getattr__(name: str) -> Any:
    # The matcher brings the road graph, shapely and osmium with it: it is imported when first
    # used, so that reading the parameters (app.estimation.params, the settings) stays cheap.
    if name == "match_trip":
        from app.matching.matcher import match_trip

        return match_trip
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
