"""A process-local memo of the public reads' answers, invalidated by the database.

The published features are already serialised in the database (`segment_features`), so a
read is one round trip; this memo saves that round trip for the answers a process has given
recently. It is only correct while something tells it, promptly, every change to what the
reads return: on PostgreSQL that is a `LISTEN` connection (`app.store.async_reads`) fed by
triggers on `segments`, `segment_estimates` and `segment_features` (migration 0008), which
call `invalidate` with the segment ids a statement changed, or `invalidate_all`.

Rules that keep it from serving what the database no longer holds:

- Nothing is kept or served unless `listening` is set; losing the listener clears the memo.
- An answer read from the database is kept only if no invalidation that could concern it
  arrived since the read began (`ticket()` before the read, `put_*(..., ticket)` after): a
  read that raced a write and saw the old rows is dropped, not kept.
- One segment's answer is dropped by an invalidation of that segment; every bbox page is
  dropped by any invalidation (a page's membership depends on segments it does not hold).
- Each answer lives at most `ttl_s`: a bound on staleness should a notification ever be lost
  without the listener noticing (the API's `Cache-Control: max-age` allows as much). Each
  answer's life is drawn between (1 - `ttl_spread`) and 1 times `ttl_s`, so that answers kept
  together (a client paging through a region) are not all read again at the same moment.
- The memo holds at most `max_bytes` of bodies, least recently used first out.
- An answer read in the last quarter of its life asks its reader, once, to refresh it in the
  background (`lookup_*`): the refreshed answer obeys the same race rule and starts a new life.
- Past its life an answer is not served again as it is, with one exception, for at most
  `stale_s` more (stale-while-revalidate, RFC 5861's rule for HTTP caches): while it is still
  kept (no change concerned it: every one drops it) the first read then serves it and refreshes
  it in the background, and reads during that refresh serve it too. So an answer is served at
  most `ttl_s` + `stale_s` after its read, and never after a change that concerned it was
  notified; a first read after a quiet while does not wait for the database. A refresh that
  fails forgets its answer (`forget_*`).

Pure Python: no database, no web imports. Not thread-safe: it is used from the event loop.
"""

from __future__ import annotations

import random
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass
from typing import Generic, TypeVar

from app.store.features import FeatureBytes, JoinedPage

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

# invalidated segment ids remembered for the race rule; beyond this many the memo forgets
# them and refuses every read in flight instead (a bulk import changes more than this)
MAX_TRACKED_IDS = 200_000


@dataclass
class MemoStats:
    """Counters since the process started (for tests and operators)."""

    hits: int = 0
    misses: int = 0
    kept: int = 0
    refused: int = 0  # answers not kept: an invalidation arrived during their read
    invalidations: int = 0
    clears: int = 0
    stale_hits: int = 0  # of `hits`: answers past their life, served while being refreshed


# An answer read again in the last quarter of its life is refreshed in the background (the
# caller reads it from the database while the kept one is still served): a key in steady use
# never comes to a miss by its age alone.
REFRESH_AT = 0.75


@dataclass
class _Entry(Generic[V]):
    value: V
    size_bytes: int
    expires_s: float  # time.monotonic() deadline of its life
    stale_until_s: float  # the deadline past its life while a refresh is due or running
    refresh_s: float  # from then on, the next read asks for a refresh (once)
    refresh_claimed: bool = False


class _Lru(Generic[K, V]):
    def __init__(self) -> None:
        self.items: OrderedDict[K, _Entry[V]] = OrderedDict()
        self.size_bytes = 0

    def get(self, key: K, now_s: float) -> tuple[V | None, bool, bool]:
        """The kept value (None: none, or past its life and its stale window), whether the
        caller should refresh it (True once, from the last part of its life on) and whether
        it is past its life (served while its refresh runs)."""
        entry = self.items.get(key)
        if entry is None:
            return None, False, False
        stale = entry.expires_s <= now_s
        if stale and entry.stale_until_s <= now_s:
            self.pop(key)
            return None, False, False
        self.items.move_to_end(key)
        refresh = not entry.refresh_claimed and now_s >= entry.refresh_s
        if refresh:
            entry.refresh_claimed = True
        return entry.value, refresh, stale

    def put(self, key: K, entry: _Entry[V]) -> None:
        self.pop(key)
        self.items[key] = entry
        self.size_bytes += entry.size_bytes

    def pop(self, key: K) -> None:
        entry = self.items.pop(key, None)
        if entry is not None:
            self.size_bytes -= entry.size_bytes

    def pop_oldest(self) -> None:
        _, entry = self.items.popitem(last=False)
        self.size_bytes -= entry.size_bytes

    def clear(self) -> None:
        self.items.clear()
        self.size_bytes = 0


SegmentKey = tuple[str, int, bool]  # (segment_id, min_devices, with_profile)
PageKey = tuple[object, ...]  # the page's parameters


class ReadMemo:
    """Recent answers of `PublishedReads.feature` and `.page` (see the module docstring).

    `max_bytes`: the bodies kept at most (bytes); `ttl_s`: an answer's life (s);
    `stale_s`: how long past its life an answer no change concerned is still served while it
    is refreshed (s, 0: never); `ttl_spread`: the share of `ttl_s` by which an answer's life is
    shortened at random (0: exactly `ttl_s`); `clock`: seconds, monotonic, and `rng`
    (parameters for tests).
    """

    def __init__(
        self,
        max_bytes: int,
        ttl_s: float,
        *,
        stale_s: float = 0.0,
        ttl_spread: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        rng: random.Random | None = None,
    ) -> None:
        if not 0.0 <= ttl_spread < 1.0:
            raise ValueError(f"ttl_spread must be in [0, 1), got {ttl_spread}")
        self.max_bytes = max_bytes
        if stale_s < 0.0:
            raise ValueError(f"stale_s must be >= 0, got {stale_s}")
        self.ttl_s = ttl_s
        self.stale_s = stale_s
        self.ttl_spread = ttl_spread
        self._rng = rng or random.Random()
        self.stats = MemoStats()
        self._clock = clock
        self._segments: _Lru[SegmentKey, FeatureBytes] = _Lru()
        self._pages: _Lru[PageKey, JoinedPage] = _Lru()
        self._variants: dict[str, set[SegmentKey]] = {}  # segment id -> its kept keys
        self._listening = False
        self._tick = 0  # counts invalidations
        self._last_any = 0  # tick of the last invalidation of anything
        self._last_all = 0  # tick of the last clear (refuses every read in flight)
        self._last_by_id: dict[str, int] = {}

    # --- the listener's side ----------------------------------------------------------------

    @property
    def listening(self) -> bool:
        return self._listening

    def start_listening(self) -> None:
        """The listener is (again) connected: what changed while it was not is unknown."""
        self.invalidate_all()
        self._listening = True

    def stop_listening(self) -> None:
        """The listener is lost: nothing is served or kept until it is back."""
        self._listening = False
        self.invalidate_all()

    def invalidate(self, segment_ids: Iterable[str]) -> None:
        """Those segments' rows changed: drop their answers and every page."""
        self._tick += 1
        self._last_any = self._tick
        self.stats.invalidations += 1
        for segment_id in segment_ids:
            self._last_by_id[segment_id] = self._tick
            for key in self._variants.pop(segment_id, ()):
                self._segments.pop(key)
        self._pages.clear()
        if len(self._last_by_id) > MAX_TRACKED_IDS:
            self._last_by_id.clear()
            self._last_all = self._tick

    def invalidate_all(self) -> None:
        """Anything may have changed (a TRUNCATE, a lost or new listener)."""
        self._tick += 1
        self._last_any = self._last_all = self._tick
        self.stats.clears += 1
        self._segments.clear()
        self._pages.clear()
        self._variants.clear()
        self._last_by_id.clear()

    # --- the reads' side --------------------------------------------------------------------

    def ticket(self) -> int | None:
        """Taken before a database read: what `put_*` needs to tell whether it raced a
        write. None when the memo is off (not listening)."""
        return self._tick if self._listening else None

    def segment(self, key: SegmentKey) -> FeatureBytes | None:
        return self.lookup_segment(key)[0]

    def page(self, key: PageKey) -> JoinedPage | None:
        return self.lookup_page(key)[0]

    def lookup_segment(self, key: SegmentKey) -> tuple[FeatureBytes | None, bool]:
        """The kept answer, and whether the caller should refresh it (read it again from the
        database and `put_segment` it, while this one is served)."""
        if not self._listening:
            return None, False
        return self._served(self._segments.get(key, self._clock()))

    def lookup_page(self, key: PageKey) -> tuple[JoinedPage | None, bool]:
        """As `lookup_segment`, for a bbox page."""
        if not self._listening:
            return None, False
        return self._served(self._pages.get(key, self._clock()))

    def forget_segment(self, key: SegmentKey) -> None:
        """Drop a kept answer (its background refresh failed: it is not served stale)."""
        self._segments.pop(key)

    def forget_page(self, key: PageKey) -> None:
        """As `forget_segment`, for a bbox page."""
        self._pages.pop(key)

    def put_segment(self, key: SegmentKey, value: FeatureBytes, ticket: int | None) -> None:
        segment_id = key[0]
        if ticket is None:
            return
        if not self._may_keep(ticket) or self._last_by_id.get(segment_id, 0) > ticket:
            self.stats.refused += 1
            return
        self._segments.put(key, self._entry(value, len(value.body) + len(value.etag)))
        self._variants.setdefault(segment_id, set()).add(key)
        self.stats.kept += 1
        self._evict()

    def put_page(self, key: PageKey, value: JoinedPage, ticket: int | None) -> None:
        if ticket is None:
            return
        if not self._may_keep(ticket) or self._last_any > ticket:
            self.stats.refused += 1
            return
        # counted twice: its bodies, and the collection its reader renders from them
        # (`JoinedPage.rendered`: about the same bytes again, once per URL)
        self._pages.put(key, self._entry(value, 2 * (len(value.bodies) + len(value.etags))))
        self.stats.kept += 1
        self._evict()

    @property
    def size_bytes(self) -> int:
        return self._segments.size_bytes + self._pages.size_bytes

    def _may_keep(self, ticket: int) -> bool:
        return self._listening and self._last_all <= ticket

    def _entry(self, value: V, size_bytes: int) -> _Entry[V]:
        life_s = self.ttl_s * (1.0 - self.ttl_spread * self._rng.random())
        now_s = self._clock()
        expires_s = now_s + life_s
        return _Entry(
            value, size_bytes, expires_s, expires_s + self.stale_s, now_s + REFRESH_AT * life_s
        )

    def _served(self, found: tuple[V | None, bool, bool]) -> tuple[V | None, bool]:
        value, refresh, stale = found
        if value is None:
            self.stats.misses += 1
        else:
            self.stats.hits += 1
            self.stats.stale_hits += stale
        return value, refresh

    def _evict(self) -> None:
        # pages first: they are larger and cheaper to lose (any write drops them anyway)
        while self.size_bytes > self.max_bytes and self._pages.items:
            self._pages.pop_oldest()
        while self.size_bytes > self.max_bytes and self._segments.items:
            key = next(iter(self._segments.items))
            segment_id = key[0]
            variants = self._variants.get(segment_id)
            if variants is not None:
                variants.discard(key)
                if not variants:
                    del self._variants[segment_id]
            self._segments.pop_oldest()
