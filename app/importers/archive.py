"""Read the files of an export (a zip archive, a folder or a single file) safely, in memory.

Exports arrive as untrusted uploads, so a zip archive is never extracted to disk: members are
read into memory one by one, and only the ones an importer asks for. Members whose name is
absolute or climbs out of the archive (``..``) are ignored with a note; the uncompressed total
and each member's compression ratio are capped (zip bombs); a damaged or truncated archive is a
`LoggerFormatError`, never a crash.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from app.importers.result import LoggerFormatError

_MIB = 1 << 20
_CHUNK_BYTES = _MIB


@dataclass(frozen=True)
class ArchiveLimits:
    """Bounds on what reading an export may cost.

    Attributes
    ----------
    max_total_bytes : uncompressed bytes read from one export (and the largest file accepted).
    max_ratio : largest uncompressed/compressed size ratio of a zip member; CSV exports
        compress about 3-10:1, zip bombs 1000:1 and more.
    ratio_min_bytes : members smaller than this are exempt from the ratio check (a tiny, very
        repetitive file is harmless).
    max_members : entries in a zip's central directory.
    """

    max_total_bytes: int = 512 * _MIB
    max_ratio: float = 100.0
    ratio_min_bytes: int = _MIB
    max_members: int = 10_000


DEFAULT_LIMITS = ArchiveLimits()

_DRIVE = re.compile(r"^[A-Za-z]:")
# what zipfile can inflate; anything else would fail deep inside the reader
_COMPRESSION_METHODS = frozenset(
    {zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA}
)


def content_digest(file_hashes: Iterable[str]) -> str:
    """One hex digest for a set of files, from their sha256 hex digests.

    Names and order are left out, so a zip, the folder it extracts to and (for one-file
    exports) the bare file give the same digest, hence the same default trip id.
    """
    h = hashlib.sha256()
    for file_hash in sorted(file_hashes):
        h.update(file_hash.encode("ascii"))
    return h.hexdigest()


def file_digest(data: bytes) -> str:
    """`content_digest` of a single file's bytes."""
    return content_digest([hashlib.sha256(data).hexdigest()])


def safe_member_name(raw: str) -> str | None:
    """The member's path as a clean relative POSIX path, or None when it is unsafe.

    Unsafe means absolute (``/x``, ``C:x``) or containing a ``..`` component: such a name would
    write outside the target folder if the archive were ever extracted, and no logger makes one.
    """
    name = raw.replace("\\", "/")
    if name.startswith("/") or _DRIVE.match(name):
        return None
    parts = [p for p in name.split("/") if p not in ("", ".")]
    if not parts or any(p == ".." for p in parts):
        return None
    return "/".join(parts)


def _mib(n: int) -> str:
    return f"{n / _MIB:.1f} MiB"


@dataclass
class ExportFiles:
    """The files of one export, read lazily and within `ArchiveLimits`.

    Use `open_export` to make one. ``names`` lists the safe relative paths of the files;
    `read` returns a file's bytes. ``digest`` identifies the content read so far (the same for a
    zip and for the folder it extracts to).
    """

    label: str
    names: list[str]
    limits: ArchiveLimits
    notes: list[str] = field(default_factory=list)
    _zip: zipfile.ZipFile | None = None
    _infos: dict[str, zipfile.ZipInfo] = field(default_factory=dict)
    _root: Path | None = None
    _read_total: int = 0
    _hashes: dict[str, str] = field(default_factory=dict)

    @property
    def is_zip(self) -> bool:
        return self._zip is not None

    def read(self, name: str) -> bytes:
        """Read one file completely, enforcing the size and ratio limits."""
        data = self._read_zip(name) if self._zip is not None else self._read_dir(name)
        self._hashes[name] = hashlib.sha256(data).hexdigest()
        return data

    def peek(self, name: str, n_bytes: int = 4096) -> bytes:
        """The first bytes of a file (decompressing no more than that), for format sniffing."""
        if self._zip is not None:
            info = self._member(name)
            try:
                with self._zip.open(info) as fh:
                    return fh.read(n_bytes)
            except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
                raise LoggerFormatError(f"{self.label}: member {name} is damaged ({exc})") from exc
            except RuntimeError as exc:
                raise LoggerFormatError(f"{self.label}: cannot read member {name}: {exc}") from exc
        assert self._root is not None
        with (self._root / name).open("rb") as fh:
            return fh.read(n_bytes)

    def digest(self) -> str:
        """`content_digest` of the files read so far."""
        return content_digest(self._hashes.values())

    def _member(self, name: str) -> zipfile.ZipInfo:
        info = self._infos[name]
        if info.compress_type not in _COMPRESSION_METHODS:
            raise LoggerFormatError(
                f"{self.label}: member {name} uses compression method {info.compress_type}, "
                "which zip exports do not use"
            )
        return info

    def _charge(self, name: str, n_bytes: int) -> None:
        self._read_total += n_bytes
        if self._read_total > self.limits.max_total_bytes:
            raise LoggerFormatError(
                f"{self.label}: reading {name} brings the export past "
                f"{_mib(self.limits.max_total_bytes)} uncompressed, the most one upload may hold"
            )

    def _read_zip(self, name: str) -> bytes:
        assert self._zip is not None
        info = self._member(name)
        if info.flag_bits & 0x1:
            raise LoggerFormatError(f"{self.label}: member {name} is encrypted")
        self._check_ratio(name, info.file_size, info.compress_size)
        if self._read_total + info.file_size > self.limits.max_total_bytes:
            raise LoggerFormatError(
                f"{self.label}: member {name} holds {_mib(info.file_size)} uncompressed, more "
                f"than the {_mib(self.limits.max_total_bytes)} one upload may hold"
            )
        chunks: list[bytes] = []
        got = 0
        try:
            with self._zip.open(info) as fh:
                while True:
                    chunk = fh.read(_CHUNK_BYTES)
                    if not chunk:
                        break
                    got += len(chunk)
                    # the central directory's sizes may lie: count what really comes out
                    self._charge(name, len(chunk))
                    self._check_ratio(name, got, info.compress_size)
                    chunks.append(chunk)
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
            raise LoggerFormatError(
                f"{self.label}: member {name} is damaged or truncated ({exc})"
            ) from exc
        except RuntimeError as exc:
            raise LoggerFormatError(f"{self.label}: cannot read member {name}: {exc}") from exc
        return b"".join(chunks)

    def _check_ratio(self, name: str, size: int, compressed: int) -> None:
        if size < self.limits.ratio_min_bytes:
            return
        ratio = size / max(compressed, 1)
        if ratio > self.limits.max_ratio:
            raise LoggerFormatError(
                f"{self.label}: member {name} expands {ratio:.0f}:1 ({_mib(size)} from "
                f"{compressed} bytes), more than the {self.limits.max_ratio:.0f}:1 allowed "
                "(a zip bomb, not a logger export)"
            )

    def _read_dir(self, name: str) -> bytes:
        assert self._root is not None
        path = self._root / name
        size = path.stat().st_size
        if self._read_total + size > self.limits.max_total_bytes:
            raise LoggerFormatError(
                f"{self.label}: {name} holds {_mib(size)}, more than the "
                f"{_mib(self.limits.max_total_bytes)} one import may hold"
            )
        data = path.read_bytes()
        self._charge(name, len(data))
        return data


def source_label(source: str | Path | bytes) -> str:
    """How messages name an export: its file name, or "upload" for bytes."""
    if isinstance(source, bytes | bytearray | memoryview):
        return "upload"
    return Path(source).name


def head_bytes(source: str | Path | bytes, n_bytes: int = 64) -> bytes:
    """The first bytes of a file or of bytes (empty for a folder), for telling formats apart."""
    if isinstance(source, bytes | bytearray | memoryview):
        return bytes(source[:n_bytes])
    path = Path(source)
    if path.is_dir():
        return b""
    try:
        with path.open("rb") as fh:
            return fh.read(n_bytes)
    except OSError as exc:
        raise LoggerFormatError(f"cannot read {path}: {exc.strerror or exc}") from exc


def is_archive(source: str | Path | bytes) -> bool:
    """A zip archive (by its magic number) or a folder: something `open_export` reads."""
    if not isinstance(source, bytes | bytearray | memoryview) and Path(source).is_dir():
        return True
    return head_bytes(source, 4) in (b"PK\x03\x04", b"PK\x05\x06")


def read_limited(source: str | Path | bytes, limits: ArchiveLimits, what: str) -> bytes:
    """The bytes of a single-file export (path or bytes), refusing files above the size cap."""
    if isinstance(source, bytes | bytearray | memoryview):
        data = bytes(source)
    else:
        path = Path(source)
        try:
            size = path.stat().st_size
            if size > limits.max_total_bytes:
                raise LoggerFormatError(
                    f"{path.name}: {_mib(size)} is more than the {_mib(limits.max_total_bytes)} "
                    f"one {what} may hold"
                )
            data = path.read_bytes()
        except OSError as exc:
            raise LoggerFormatError(f"cannot read {path}: {exc.strerror or exc}") from exc
    if len(data) > limits.max_total_bytes:
        raise LoggerFormatError(
            f"{what}: {_mib(len(data))} is more than the {_mib(limits.max_total_bytes)} allowed"
        )
    return data


def open_export(source: str | Path | bytes, limits: ArchiveLimits = DEFAULT_LIMITS) -> ExportFiles:
    """Open a zip archive (path or bytes) or a folder as `ExportFiles`."""
    if not isinstance(source, bytes | bytearray | memoryview) and Path(source).is_dir():
        return _open_dir(Path(source), limits)
    label = source_label(source)
    data = read_limited(source, limits, "zip archive")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
        raise LoggerFormatError(
            f"{label}: not a readable zip archive ({exc}); the file may be truncated"
        ) from exc
    infos = zf.infolist()
    if len(infos) > limits.max_members:
        raise LoggerFormatError(
            f"{label}: {len(infos)} entries, more than the {limits.max_members} a logger export has"
        )
    files = ExportFiles(label=label, names=[], limits=limits, _zip=zf)
    for info in infos:
        if info.is_dir():
            continue
        name = safe_member_name(info.filename)
        if name is None:
            files.notes.append(
                f"ignored archive member {info.filename!r}: its path is absolute or leaves the "
                "archive"
            )
            continue
        if name in files._infos:
            raise LoggerFormatError(f"{label}: member {name} appears twice in the archive")
        files._infos[name] = info
        files.names.append(name)
    return files


def _open_dir(root: Path, limits: ArchiveLimits) -> ExportFiles:
    def regular_files(folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir() if p.is_file() and not p.is_symlink())

    files_here = regular_files(root)
    subdirs = [p for p in root.iterdir() if p.is_dir() and not p.is_symlink()]
    # an unzipped iOS export is a folder holding one folder with the CSVs
    if not any(p.suffix.lower() == ".csv" for p in files_here) and len(subdirs) == 1:
        root = subdirs[0]
        files_here = regular_files(root)
    return ExportFiles(
        label=root.name, names=[p.name for p in files_here], limits=limits, _root=root
    )


def locate(files: ExportFiles, wanted: Iterable[str]) -> dict[str, str]:
    """Map each wanted file name (case-insensitive) to its path inside the export.

    The files must sit together in one folder (the archive's root or its one top folder); two
    folders each holding a recording are refused rather than mixed.
    """
    want = {w.lower(): w for w in wanted}
    by_dir: dict[str, dict[str, str]] = {}
    for name in files.names:
        folder, _, base = name.rpartition("/")
        key = want.get(base.lower())
        if key is not None:
            by_dir.setdefault(folder, {})[key] = name
    if len(by_dir) > 1:
        folders = ", ".join(repr(d or "/") for d in sorted(by_dir))
        raise LoggerFormatError(
            f"{files.label}: the archive holds several recordings (folders {folders}); "
            "import them one at a time"
        )
    return next(iter(by_dir.values()), {})
