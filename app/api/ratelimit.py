"""Rate limits: token buckets per device token (and, if enabled, per client address).

A bucket holds up to `burst` tokens and refills at `rate_per_s`; a request takes one token or
is refused with 429 and a `Retry-After` of the seconds until a token is back.

- With `ROADGRADE_REDIS_URL`, the buckets live in Redis and are shared by every API process:
  one Lua script reads, refills and takes atomically, on Redis's own clock (`TIME`), so API
  hosts with skewed clocks agree.
- Without Redis (the embedded default), they live in this process.
- **Redis down**: the limiter fails *open to a local bucket*: each API process goes on limiting
  with its own in-process bucket (a client can then get up to the limit once per process), logs
  one warning per outage, and retries Redis after `REDIS_RETRY_S`. Uploads are never refused
  because the limiter's store is unreachable, and never let through unlimited either.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

from app.api.errors import ApiError
from app.settings import Settings

log = logging.getLogger(__name__)

# After a Redis error, the local buckets are used for this long before Redis is tried again
# (so that an outage costs one failed connection attempt per period, not one per request).
REDIS_RETRY_S = 5.0
_REDIS_TIMEOUT_S = 0.25
_KEY_PREFIX = "roadgrade:ratelimit:"

# KEYS[1] bucket; ARGV: rate per second, burst, cost. Returns {allowed, retry_after_s as text}
# (a Lua number returned as such would be truncated to an integer).
_TOKEN_BUCKET_LUA = """
local rate = tonumber(ARGV[1])
local burst = tonumber(ARGV[2])
local cost = tonumber(ARGV[3])
local now_parts = redis.call('TIME')
local now = tonumber(now_parts[1]) + tonumber(now_parts[2]) / 1000000
local state = redis.call('HMGET', KEYS[1], 'tokens', 'ts')
local tokens = tonumber(state[1])
local ts = tonumber(state[2])
if tokens == nil or ts == nil then
  tokens = burst
  ts = now
end
tokens = math.min(burst, tokens + math.max(0, now - ts) * rate)
local allowed = 0
local retry = 0
if tokens >= cost then
  tokens = tokens - cost
  allowed = 1
else
  retry = (cost - tokens) / rate
end
redis.call('HSET', KEYS[1], 'tokens', tostring(tokens), 'ts', tostring(now))
redis.call('PEXPIRE', KEYS[1], math.ceil(burst / rate * 1000) + 1000)
return {allowed, tostring(retry)}
"""


class TooManyRequestsError(ApiError):
    status_code = 429

    def __init__(self, retry_after_s: float, what: str) -> None:
        seconds = max(1, math.ceil(retry_after_s))
        super().__init__(
            f"rate limit of {what} exceeded; retry in {seconds} s",
            {"Retry-After": str(seconds)},
        )


@dataclass(frozen=True)
class Limit:
    """`burst` requests at once, `rate_per_s` sustained; rate 0 disables the limit."""

    name: str
    rate_per_s: float
    burst: int

    @property
    def enabled(self) -> bool:
        return self.rate_per_s > 0


@dataclass(frozen=True)
class Decision:
    allowed: bool
    retry_after_s: float
    backend: str  # "redis" or "local"


class LocalBuckets:
    """In-process token buckets (thread-safe), keyed by limit name and client key."""

    # Full buckets are forgotten after this many keys, so that a flood of distinct keys
    # (addresses) cannot grow the dictionary without bound.
    MAX_KEYS = 100_000

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state: dict[str, tuple[float, float]] = {}

    def take(self, limit: Limit, key: str, now: float | None = None) -> Decision:
        t = time.monotonic() if now is None else now
        k = f"{limit.name}:{key}"
        with self._lock:
            tokens, ts = self._state.get(k, (float(limit.burst), t))
            tokens = min(float(limit.burst), tokens + max(0.0, t - ts) * limit.rate_per_s)
            if tokens >= 1.0:
                self._state[k] = (tokens - 1.0, t)
                if len(self._state) > self.MAX_KEYS:
                    self._forget_full(t, limit)
                return Decision(True, 0.0, "local")
            self._state[k] = (tokens, t)
            return Decision(False, (1.0 - tokens) / limit.rate_per_s, "local")

    def _forget_full(self, now: float, limit: Limit) -> None:
        # a bucket idle for burst / rate seconds is full again: dropping it changes nothing
        idle_s = limit.burst / limit.rate_per_s
        for k in [k for k, (_, ts) in self._state.items() if now - ts >= idle_s]:
            del self._state[k]


class RateLimiter:
    """The API's limiter; one per process, built in the app's lifespan."""

    def __init__(
        self,
        *,
        uploads: Limit,
        requests: Limit,
        public: Limit,
        redis_url: str | None = None,
    ) -> None:
        self.uploads = uploads
        self.requests = requests
        self.public = public
        self.local = LocalBuckets()
        self._redis: Any = None
        self._script: Any = None
        self._redis_down_until = 0.0
        self._lock = threading.Lock()
        if redis_url:
            import redis

            self._redis = redis.Redis.from_url(
                redis_url,
                socket_timeout=_REDIS_TIMEOUT_S,
                socket_connect_timeout=_REDIS_TIMEOUT_S,
                health_check_interval=30,
            )
            self._script = self._redis.register_script(_TOKEN_BUCKET_LUA)

    @classmethod
    def from_settings(cls, settings: Settings) -> RateLimiter:
        return cls(
            uploads=Limit(
                "uploads",
                settings.rate_limits.uploads_per_min / 60.0,
                settings.rate_limits.upload_burst,
            ),
            requests=Limit(
                "requests",
                settings.rate_limits.requests_per_min / 60.0,
                settings.rate_limits.request_burst,
            ),
            public=Limit(
                "public",
                settings.rate_limits.public_per_min / 60.0,
                settings.rate_limits.public_burst,
            ),
            redis_url=settings.worker.redis_url,
        )

    @property
    def shared(self) -> bool:
        """True while the buckets are in Redis (shared by all API processes)."""
        return self._redis is not None and time.monotonic() >= self._redis_down_until

    def take(self, limit: Limit, key: str) -> Decision:
        if self._redis is not None and time.monotonic() >= self._redis_down_until:
            try:
                allowed, retry = self._script(
                    keys=[f"{_KEY_PREFIX}{limit.name}:{key}"],
                    args=[limit.rate_per_s, limit.burst, 1],
                )
            except Exception as exc:  # redis.RedisError, OSError: any failure of the store
                self._redis_failed(exc)
            else:
                self._redis_recovered()
                return Decision(bool(int(allowed)), float(retry), "redis")
        return self.local.take(limit, key)

    def check(self, limit: Limit, key: str) -> None:
        """Take a token or raise `TooManyRequestsError` (429 with Retry-After)."""
        if not limit.enabled:
            return
        decision = self.take(limit, key)
        if not decision.allowed:
            raise TooManyRequestsError(decision.retry_after_s, limit.name)

    def _redis_failed(self, exc: Exception) -> None:
        with self._lock:
            first = self._redis_down_until == 0.0
            self._redis_down_until = time.monotonic() + REDIS_RETRY_S
        if first:
            log.warning(
                "rate limiter: Redis unreachable (%s); limiting with in-process buckets and "
                "retrying Redis every %.0f s",
                exc,
                REDIS_RETRY_S,
            )

    def _redis_recovered(self) -> None:
        if self._redis_down_until == 0.0:
            return
        with self._lock:
            self._redis_down_until = 0.0
        log.warning("rate limiter: Redis reachable again; buckets are shared again")

    def close(self) -> None:
        if self._redis is not None:
            self._redis.close()
