"""gzip decompression for trip files and upload bodies: ISA-L's inflate where python-isal is
installed (the same API as zlib; 0.13 s against 0.27 s for an hour-long trip's 18.7 MB), zlib
otherwise. The callers cap the output themselves (`decompressobj().decompress(data,
max_length)`), which both libraries honour the same way."""

from __future__ import annotations

import types
import zlib
from typing import Any

_inflate: types.ModuleType = zlib
ERRORS: tuple[type[Exception], ...] = (zlib.error,)
try:
    from isal import isal_zlib

    _inflate = isal_zlib
    ERRORS = (zlib.error, isal_zlib.error)  # type: ignore[assignment]
except ImportError:  # a platform without its wheels: the standard library
    pass


def gzip_decompressobj() -> Any:
    """A decompressor of one gzip member (zlib's ``decompressobj(16 + MAX_WBITS)``)."""
    return _inflate.decompressobj(16 + zlib.MAX_WBITS)
