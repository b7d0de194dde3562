"""The published summary's spread median (app.store.published) is np.median's number, exactly,
without its per-call overhead (it runs for every feature of every OGC items page)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.store.published import _median_deg

spreads = arrays(
    np.float32,
    st.integers(0, 300),
    elements=st.one_of(
        st.floats(0, 30, width=32), st.just(np.float32(np.nan)), st.just(np.float32(np.inf))
    ),
)


@given(spreads)
@settings(max_examples=300, deadline=None)
def test_the_median_of_the_known_bins_is_numpys(values: np.ndarray) -> None:
    known = values[np.isfinite(values)]
    got = _median_deg(values)
    if known.size == 0:
        assert got is None
    else:
        assert got == float(np.median(known))
        assert isinstance(got, float)
