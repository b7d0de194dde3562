"""The process-local memo of public reads (`app.store.memo`): what it keeps, what drops it,
and the race rule that keeps a read which saw old rows from being kept."""

from __future__ import annotations

from app.store.bbox import BBox
from app.store.features import FeatureBytes, JoinedPage
from app.store.memo import ReadMemo


class Clock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def _feature(segment_id: str, size: int = 10) -> FeatureBytes:
    return FeatureBytes(segment_id, b"x" * size, '"e"')


PAGE_KEY = (BBox(0.0, 0.0, 1.0, 1.0), 3, None, 100, True)
PAGE = JoinedPage(b"a,b", '"1"\n"2"', 2, None)


def _listening(max_bytes: int = 10_000, ttl_s: float = 30.0, clock: Clock | None = None):
    memo = ReadMemo(max_bytes, ttl_s, ttl_spread=0.0, clock=clock or Clock())
    memo.start_listening()
    return memo


def test_nothing_is_kept_or_served_while_not_listening() -> None:
    memo = ReadMemo(10_000, 30.0)
    assert memo.ticket() is None
    memo.put_segment(("a", 3, True), _feature("a"), memo.ticket())
    assert memo.segment(("a", 3, True)) is None
    memo.start_listening()
    memo.put_segment(("a", 3, True), _feature("a"), memo.ticket())
    assert memo.segment(("a", 3, True)) == _feature("a")
    memo.stop_listening()  # the listener is lost: everything goes
    assert memo.segment(("a", 3, True)) is None
    memo.start_listening()
    assert memo.segment(("a", 3, True)) is None


def test_an_invalidation_drops_that_segment_and_every_page() -> None:
    memo = _listening()
    for key in (("a", 3, True), ("a", 3, False), ("a", 0, True), ("b", 3, True)):
        memo.put_segment(key, _feature(key[0]), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    assert memo.page(PAGE_KEY) == PAGE
    memo.invalidate(["a"])
    assert memo.segment(("a", 3, True)) is None
    assert memo.segment(("a", 3, False)) is None
    assert memo.segment(("a", 0, True)) is None
    assert memo.segment(("b", 3, True)) == _feature("b")
    assert memo.page(PAGE_KEY) is None
    memo.invalidate_all()
    assert memo.segment(("b", 3, True)) is None
    assert memo.size_bytes == 0


def test_a_read_that_raced_a_write_is_not_kept() -> None:
    memo = _listening()
    ticket = memo.ticket()  # a read of "a" and of a page begins
    memo.invalidate(["a"])  # a write to "a" commits while they are in flight
    memo.put_segment(("a", 3, True), _feature("a"), ticket)
    memo.put_page(PAGE_KEY, PAGE, ticket)
    assert memo.segment(("a", 3, True)) is None
    assert memo.page(PAGE_KEY) is None
    assert memo.stats.refused == 2
    # a write to another segment does not concern "b"'s read, but does the page's
    memo.put_segment(("b", 3, True), _feature("b"), ticket)
    assert memo.segment(("b", 3, True)) == _feature("b")
    # a read that began after the write is kept
    memo.put_segment(("a", 3, True), _feature("a"), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    assert memo.segment(("a", 3, True)) == _feature("a")
    assert memo.page(PAGE_KEY) == PAGE


def test_a_read_in_flight_across_a_clear_or_a_lost_listener_is_not_kept() -> None:
    memo = _listening()
    ticket = memo.ticket()
    memo.invalidate_all()
    memo.put_segment(("a", 3, True), _feature("a"), ticket)
    assert memo.segment(("a", 3, True)) is None
    ticket = memo.ticket()
    memo.stop_listening()
    memo.start_listening()
    memo.put_segment(("a", 3, True), _feature("a"), ticket)
    assert memo.segment(("a", 3, True)) is None


def test_too_many_invalidated_ids_refuse_every_read_in_flight(monkeypatch) -> None:
    import app.store.memo as memo_module

    monkeypatch.setattr(memo_module, "MAX_TRACKED_IDS", 5)
    memo = _listening()
    ticket = memo.ticket()
    memo.invalidate([f"s{i}" for i in range(6)])  # "b" not among them, but forgotten
    memo.put_segment(("b", 3, True), _feature("b"), ticket)
    assert memo.segment(("b", 3, True)) is None


def test_an_answer_lives_at_most_its_ttl() -> None:
    clock = Clock()
    memo = _listening(ttl_s=30.0, clock=clock)
    memo.put_segment(("a", 3, True), _feature("a"), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    clock.now_s += 29.9
    assert memo.segment(("a", 3, True)) is not None and memo.page(PAGE_KEY) is not None
    clock.now_s += 0.2
    assert memo.segment(("a", 3, True)) is None and memo.page(PAGE_KEY) is None
    assert memo.size_bytes == 0


def test_answers_kept_together_expire_spread_over_the_last_half_of_the_ttl() -> None:
    import random

    clock = Clock()
    memo = ReadMemo(10**6, 30.0, clock=clock, rng=random.Random(1))
    memo.start_listening()
    for i in range(200):
        memo.put_segment((f"s{i}", 3, True), _feature(f"s{i}"), memo.ticket())

    def alive() -> int:
        return sum(memo.segment((f"s{i}", 3, True)) is not None for i in range(200))

    clock.now_s += 14.9
    assert alive() == 200  # none before half the TTL
    clock.now_s += 7.5
    assert 50 < alive() < 150  # about half by three quarters
    clock.now_s += 7.7
    assert alive() == 0  # none beyond the TTL


def test_the_memo_keeps_at_most_its_bytes_pages_first_then_least_recent() -> None:
    memo = _listening(max_bytes=100)  # a feature here is 10 + 3 bytes
    for name in "abcdef":
        memo.put_segment((name, 3, True), _feature(name), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())  # (3 + 7) x 2 bytes (and its rendering): 98
    assert memo.size_bytes == 6 * 13 + 2 * 10
    memo.segment(("a", 3, True))  # "a" is now the most recent
    memo.put_segment(("g", 3, True), _feature("g"), memo.ticket())  # 111 > 100
    assert memo.page(PAGE_KEY) is None  # the page went first
    assert memo.size_bytes == 7 * 13
    memo.put_segment(("h", 3, True), _feature("h"), memo.ticket())  # then the oldest: "b"
    assert memo.segment(("b", 3, True)) is None
    assert memo.segment(("a", 3, True)) is not None
    assert memo.size_bytes <= 100
    memo.invalidate(["b"])  # an evicted segment's invalidation is harmless
    assert memo.segment(("a", 3, True)) is not None


def test_an_answer_read_late_in_its_life_asks_once_for_a_refresh() -> None:
    clock = Clock()
    memo = _listening(ttl_s=40.0, clock=clock)  # no spread: refresh due at 30 s, expiry at 40
    key = ("a", 3, True)
    memo.put_segment(key, _feature("a"), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    clock.now_s += 29.9
    assert memo.lookup_segment(key) == (_feature("a"), False)
    clock.now_s += 0.2
    assert memo.lookup_segment(key) == (_feature("a"), True)  # this reader refreshes it
    assert memo.lookup_segment(key) == (_feature("a"), False)  # the others do not
    assert memo.lookup_page(PAGE_KEY) == (PAGE, True)
    # the refresh's read, taken now, starts a new life
    memo.put_segment(key, _feature("a", 11), memo.ticket())
    clock.now_s += 29.9
    assert memo.lookup_segment(key) == (_feature("a", 11), False)
    clock.now_s += 10.2  # 40.1 s after the refresh
    assert memo.lookup_segment(key) == (None, False)
    assert memo.lookup_page(PAGE_KEY) == (None, False)  # never refreshed: expired


def test_a_refresh_that_raced_a_write_is_not_kept() -> None:
    clock = Clock()
    memo = _listening(ttl_s=40.0, clock=clock)
    key = ("a", 3, True)
    memo.put_segment(key, _feature("a"), memo.ticket())
    clock.now_s += 31.0
    assert memo.lookup_segment(key)[1]
    ticket = memo.ticket()  # the refresh's read begins ...
    memo.invalidate(["a"])  # ... a write lands ...
    memo.put_segment(key, _feature("a", 11), ticket)  # ... and its old rows are not kept
    assert memo.lookup_segment(key) == (None, False)


def test_past_its_life_an_answer_is_served_while_it_is_refreshed_then_not() -> None:
    clock = Clock()
    memo = ReadMemo(10_000, 40.0, stale_s=20.0, ttl_spread=0.0, clock=clock)
    memo.start_listening()
    key = ("a", 3, True)
    memo.put_segment(key, _feature("a"), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    clock.now_s += 45.0  # past its life, nobody read it in its last quarter
    assert memo.lookup_segment(key) == (_feature("a"), True)  # served; this reader refreshes
    assert memo.lookup_segment(key) == (_feature("a"), False)  # served during the refresh
    assert (memo.stats.hits, memo.stats.stale_hits, memo.stats.misses) == (2, 2, 0)
    memo.put_segment(key, _feature("a", 11), memo.ticket())  # the refresh: a new life
    clock.now_s += 39.0
    assert memo.lookup_segment(key) == (_feature("a", 11), True)  # in its last quarter
    assert memo.stats.stale_hits == 2
    # the page, read in neither its life nor its stale window, is gone
    assert memo.lookup_page(PAGE_KEY) == (None, False)
    assert memo.size_bytes == 14


def test_a_stale_answer_is_never_served_after_a_change_or_a_failed_refresh() -> None:
    clock = Clock()
    memo = ReadMemo(10_000, 40.0, stale_s=20.0, ttl_spread=0.0, clock=clock)
    memo.start_listening()
    a, b = ("a", 3, True), ("b", 3, True)
    memo.put_segment(a, _feature("a"), memo.ticket())
    memo.put_segment(b, _feature("b"), memo.ticket())
    memo.put_page(PAGE_KEY, PAGE, memo.ticket())
    clock.now_s += 50.0
    memo.invalidate(["a"])  # a change of "a" (and so of every page)
    assert memo.lookup_segment(a) == (None, False)
    assert memo.lookup_page(PAGE_KEY) == (None, False)
    assert memo.lookup_segment(b) == (_feature("b"), True)
    memo.forget_segment(b)  # its refresh failed
    assert memo.lookup_segment(b) == (None, False)
    memo.put_segment(b, _feature("b"), memo.ticket())
    clock.now_s += 60.0  # beyond life and stale window, unread: a miss
    assert memo.lookup_segment(b) == (None, False)


def test_without_a_stale_window_an_answer_ends_with_its_life() -> None:
    clock = Clock()
    memo = _listening(ttl_s=40.0, clock=clock)  # stale_s defaults to 0
    memo.put_segment(("a", 3, True), _feature("a"), memo.ticket())
    clock.now_s += 40.0
    assert memo.lookup_segment(("a", 3, True)) == (None, False)
    assert memo.stats.stale_hits == 0
