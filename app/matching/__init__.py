"""HMM map matching of GNSS fixes, refined per IMU sample by the odometer.

`match_trip` is the entry point; see `app.matching.matcher` for the steps and
`app.matching.hmm` for the transition model.
"""

from app.matching.matcher import match_trip
from app.matching.params import MatchParams
from app.matching.result import MatchedPass, MatchingError, MatchResult

__all__ = ["MatchParams", "MatchResult", "MatchedPass", "MatchingError", "match_trip"]
