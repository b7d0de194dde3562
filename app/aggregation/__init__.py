"""Cross-trip aggregation (Sec. 4.3): truth discovery over anchors and drift-corrected profiles."""

from app.aggregation.segment import aggregate_segment
from app.aggregation.truth_discovery import TruthResult, discover_truth

__all__ = ["TruthResult", "aggregate_segment", "discover_truth"]
