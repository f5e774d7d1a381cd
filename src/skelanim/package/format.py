"""Byte layout of .spu packages and .chunk files (see docs/format.md; all little-endian).

Package::

    header (32 B): magic "SKELSPU\\0" | u32 version | u32 chunk_count | u64 file_length
                   | u32 toc_length | u32 toc_crc32
    TOC (toc_length B), one entry per chunk:
        char[4] type | u32 name_length | u64 offset | u64 length | u32 crc32 | u32 flags
        | name (UTF-8), zero-padded to a multiple of 8
    payloads, each starting at a 16-byte aligned offset

Chunk file (the output of ``skelanim chunk``)::

    magic "SKELCHK\\0" | u32 version | char[4] type | u64 length | u32 crc32 | u32 name_length
    | name zero-padded to a multiple of 16 (header + name is a multiple of 16) | payload
"""
from __future__ import annotations

import mmap
import os
import stat
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from ..errors import FormatError, ChecksumError, ChunkNotFoundError, SkelanimError, UsageError

MAGIC = b"SKELSPU\0"
CHUNK_MAGIC = b"SKELCHK\0"


class Version:
    """Append-only format versions. A reader reads every version up to its own."""
    INITIAL = 1          # header, TOC, aligned payloads, CRC-32 per payload
    # CLIP: optional `times` (explicit key times, steps) and `morph_weights`; MESH: optional morph
    # targets; CLPZ: optional key-time and morph-weight sections. Version 1 files have none of these
    # and load as they are (uniform keys, no morphs).
    KEY_TIMES_AND_MORPHS = 2
    LATEST = 2


VERSION = Version.LATEST
ALIGN = 16
_HEADER = struct.Struct("<8sIIQII")            # 32 bytes
_ENTRY = struct.Struct("<4sIQQII")             # 32 bytes + name
_CHUNK_HEADER = struct.Struct("<8sI4sQII")     # 32 bytes + name
KNOWN_TYPES = ("SKEL", "CLIP", "CLPZ", "SKIN", "MESH", "META", "TRAK")


def crc32(data) -> int:
    return zlib.crc32(data) & 0xFFFFFFFF


def _pad(n, a):
    return (-n) % a


def check_type(t: str) -> bytes:
    try:
        b = t.encode("ascii") if isinstance(t, str) else bytes(t)
    except UnicodeEncodeError:          # 'USÉR' was written as 'US?R'
        raise UsageError(f"chunk type must be 4 printable ASCII characters, got {t!r}") from None
    if len(b) != 4 or not all(32 < c < 127 for c in b):
        raise UsageError(f"chunk type must be 4 printable ASCII characters, got {t!r}")
    return b


@dataclass(frozen=True)
class ChunkEntry:
    type: str
    name: str
    offset: int
    length: int
    checksum: int
    flags: int = 0


def write_package(path, chunks):
    """Write ``chunks`` (iterable of (type, name, payload bytes-like)) atomically to ``path``."""
    from ..files import atomic_write
    chunks = [(check_type(t), str(n).encode("utf-8"), memoryview(p).cast("B")) for t, n, p in chunks]
    seen = set()
    for t, n, _ in chunks:
        if (t, n) in seen:
            raise UsageError(f"two chunks of type {t.decode()} named {n.decode()!r}")
        seen.add((t, n))
    toc_len = sum(_ENTRY.size + len(n) + _pad(len(n), 8) for _, n, _ in chunks)
    off = _HEADER.size + toc_len
    off += _pad(off, ALIGN)
    entries, layout = [], []
    for t, n, p in chunks:
        entries.append(_ENTRY.pack(t, len(n), off, len(p), crc32(p), 0) + n + b"\0" * _pad(len(n), 8))
        layout.append((off, p))
        off += len(p)
        off += _pad(off, ALIGN)
    toc = b"".join(entries)
    total = off

    def fill(f):
        pos = f.write(_HEADER.pack(MAGIC, VERSION, len(chunks), total, len(toc), crc32(toc)))
        pos += f.write(toc)
        for o, p in layout:
            pos += f.write(b"\0" * (o - pos))
            pos += f.write(p)
        f.write(b"\0" * (total - pos))
    atomic_write(path, file_writer=fill)


class Package:
    """A memory-mapped .spu package. Opening reads the header and TOC only; payloads are
    checked against their CRC-32 when extracted."""

    def __init__(self, path, data, owner=None):
        self.path = os.fspath(path)
        self._data = data
        self._owner = owner
        self._verified = set()
        self._parse()

    @classmethod
    def open(cls, path) -> "Package":
        """Memory-map the package at ``path`` and read its header and table of contents (checked)."""
        from ..files import check_input
        p = Path(path)
        try:
            check_input(p, expected=".spu package")
            fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
        except FileNotFoundError:
            raise FormatError("no such file", p) from None
        except OSError as e:
            raise FormatError(f"cannot read: {e.strerror or e}", p) from None
        except SkelanimError as e:
            raise FormatError(e.problem, p) from None
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):    # swapped for a FIFO or device after the check
                raise FormatError("is not a regular file: refused", p)
            size = st.st_size
            if size < _HEADER.size:
                raise FormatError(_short(f.read(size), size), p)
            m = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        return cls(p, memoryview(m), owner=m)

    @classmethod
    def from_bytes(cls, data: bytes, path="<bytes>") -> "Package":
        """A package over bytes already in memory (``path`` names it in errors)."""
        if len(data) < _HEADER.size:
            raise FormatError(_short(bytes(data), len(data)), path)
        return cls(path, memoryview(data))

    def close(self):
        """Release the memory map (views from :meth:`extract` must not be used afterwards)."""
        self._data.release() if hasattr(self._data, "release") else None
        if self._owner is not None:
            try:
                self._owner.close()
            except BufferError:  # arrays still view the map; it closes when they are gone
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _fail(self, problem):
        raise FormatError(problem, self.path)

    def _parse(self):
        d = self._data
        magic, version, count, total, toc_len, toc_crc = _HEADER.unpack_from(d, 0)
        if magic != MAGIC:              # the file's own bytes are not echoed (docs/reliability.md)
            self._fail(_not_this(bytes(d[:64]), "a .spu package", "SKELSPU"))
        if version < 1:
            self._fail(f"unsupported .spu version {version} (this skelanim reads 1..{VERSION}; no version "
                       "below 1 was ever written: the header is damaged)")
        if version > VERSION:
            self._fail(f"unsupported .spu version {version} (this skelanim reads 1..{VERSION}; "
                       "a newer skelanim wrote it: upgrade, or re-convert the source file with this one)")
        if total != len(d):
            self._fail(f"truncated or padded: header says {total} bytes, file has {len(d)}")
        if _HEADER.size + toc_len > len(d):
            self._fail("table of contents runs past the end of the file")
        toc = d[_HEADER.size:_HEADER.size + toc_len]
        if crc32(toc) != toc_crc:
            raise ChecksumError("table of contents is corrupt (checksum mismatch)", self.path)
        self.version = version
        if count * _ENTRY.size > toc_len:
            self._fail(f"table of contents ({toc_len} bytes) is too short for {count} chunks")
        entries, index, pos = [], {}, 0
        for i in range(count):
            if pos + _ENTRY.size > toc_len:
                self._fail(f"table of contents is too short for {count} chunks")
            t, nlen, off, length, crc, flags = _ENTRY.unpack_from(toc, pos)
            pos += _ENTRY.size
            if pos + nlen > toc_len:
                self._fail(f"chunk {i}: name runs past the table of contents")
            if not all(32 < c < 127 for c in bytes(t)):
                self._fail(f"chunk {i}: type {bytes(t)!r} is not 4 printable ASCII characters")
            try:
                name = bytes(toc[pos:pos + nlen]).decode("utf-8")
            except UnicodeDecodeError:
                self._fail(f"chunk {i}: name is not valid UTF-8")
            tname = bytes(t).decode("ascii")
            pad = bytes(toc[pos + nlen:pos + nlen + _pad(nlen, 8)])
            pos += nlen + _pad(nlen, 8)
            if pos > toc_len or pad.strip(b"\0"):
                self._fail(f"chunk {i}: name padding is missing or not zero")
            if off % ALIGN or off < _HEADER.size + toc_len or off + length > len(d):
                where = (f"is not {ALIGN}-byte aligned" if off % ALIGN else
                         "overlaps the header or the table of contents" if off < _HEADER.size + toc_len else
                         f"runs past the end of the file ({len(d)} bytes)")
                self._fail(f"chunk {tname} {name!r}: payload [{off}, {off + length}) {where}")
            e = ChunkEntry(tname, name, off, length, crc, flags)
            if (tname, name) in index:
                self._fail(f"chunk {i}: a second {tname} chunk named {name!r} (entries must be unique)")
            entries.append(e)
            index[(tname, name)] = e
        if pos != toc_len:
            self._fail(f"table of contents has {toc_len - pos} bytes after its {count} chunks "
                       f"(chunk count too small?)")
        self.entries = entries
        self._index = index

    def verify(self):
        """Check every payload against its CRC-32 (ChecksumError naming the first bad chunk)."""
        for e in self.entries:
            self.extract(e.type, e.name)

    def find(self, type: str, name: str | None = None) -> ChunkEntry:
        """The table-of-contents entry of chunk ``type`` (4 characters) and ``name`` (default: the first of that type)."""
        if name is None:
            for e in self.entries:
                if e.type == type:
                    return e
            raise ChunkNotFoundError(f"no {type} chunk{self._what_there_is(type)}", self.path)
        try:
            return self._index[(type, name)]
        except KeyError:
            raise ChunkNotFoundError(f"no {type} chunk named {name!r}{self._what_there_is(type)}", self.path) from None

    def _what_there_is(self, type) -> str:
        """The chunks a failed lookup could have meant: the names of that type, else the types."""
        names = [e.name for e in self.entries if e.type == type]
        if names:
            return f" (its {type} chunks: {', '.join(repr(n) for n in names[:12])}{', ...' if len(names) > 12 else ''})"
        types = sorted({e.type for e in self.entries})
        return f" (its chunk types: {', '.join(types)})" if types else " (the package is empty)"

    def names(self, type: str) -> list[str]:
        """Names of the chunks of ``type``, in file order."""
        return [e.name for e in self.entries if e.type == type]

    def extract(self, type: str, name: str | None = None) -> memoryview:
        """The payload of one chunk, zero-copy (a view into the map), checksum verified."""
        e = self.find(type, name)
        view = self._data[e.offset:e.offset + e.length]
        if e not in self._verified:
            if crc32(view) != e.checksum:
                raise ChecksumError(f"chunk {e.type} {e.name!r} is corrupt (checksum mismatch)", self.path)
            self._verified.add(e)
        return view


def make_chunk_file(type: str, name: str, payload: bytes) -> bytes:
    t = check_type(type)
    n = str(name).encode("utf-8")
    head = _CHUNK_HEADER.pack(CHUNK_MAGIC, VERSION, t, len(payload), crc32(payload), len(n))
    return head + n + b"\0" * _pad(len(head) + len(n), ALIGN) + bytes(payload)


def _short(head, size):
    """What a file shorter than a package header is: empty, another format (its first bytes are not
    the package magic's), or a package cut short."""
    if size == 0:
        return "empty file (0 bytes)"
    if not MAGIC.startswith(head[:len(MAGIC)]):
        return _not_this(head[:64], "a .spu package", "SKELSPU")
    return f"truncated: {size} bytes, a package header needs {_HEADER.size}"


def _not_this(head, what, magic, more=""):
    """``not a .spu package (it does not begin with SKELSPU; it is a GLB (binary glTF) file, by its
    first bytes)``: what a file of another format is said to be, without echoing its bytes."""
    from ..files import sniff
    kind = sniff(head)
    return f"not {what} (it does not begin with {magic}" + (f"; it is {kind[0]}, by its first bytes" if kind else "") + f"{more})"


def read_chunk_file(path):
    from ..files import read_input
    p = Path(path)
    data = read_input(p, expected="chunk file")
    if len(data) < _CHUNK_HEADER.size:
        if not CHUNK_MAGIC.startswith(bytes(data[:len(CHUNK_MAGIC)])):      # a short file of other bytes
            raise FormatError(f"not a chunk file (it does not begin with {CHUNK_MAGIC!r}; "
                              "'skelanim chunk' makes one)", p)
        raise FormatError("truncated chunk file", p)
    magic, version, t, length, crc, nlen = _CHUNK_HEADER.unpack_from(data, 0)
    if magic != CHUNK_MAGIC:
        raise FormatError(_not_this(bytes(data[:64]), "a chunk file", "SKELCHK", "; 'skelanim chunk' makes one"), p)
    if version < 1 or version > VERSION:
        raise FormatError(f"unsupported chunk version {version}", p)
    start = _CHUNK_HEADER.size + nlen
    start += _pad(start, ALIGN)
    if start + length != len(data):
        raise FormatError(f"truncated chunk: header says {length} payload bytes, file has {max(0, len(data) - start)}", p)
    payload = data[start:]
    if crc32(payload) != crc:
        raise ChecksumError("chunk payload is corrupt (checksum mismatch)", p)
    if not all(32 < c < 127 for c in t):
        raise FormatError(f"chunk type {t!r} is not 4 printable ASCII characters", p)
    try:
        return t.decode("ascii"), data[_CHUNK_HEADER.size:_CHUNK_HEADER.size + nlen].decode("utf-8"), payload
    except UnicodeDecodeError:
        raise FormatError("chunk name is not valid UTF-8", p) from None


def pack_chunk_files(paths, out):
    chunks, first = [], {}
    for p in paths:
        t, n, payload = read_chunk_file(p)
        if (t, n) in first:            # said here, naming both files (write_package cannot)
            raise UsageError(f"a second chunk of type {t} named {n!r} (the first is {first[t, n]})", p)
        first[t, n] = p
        chunks.append((t, n, payload))
    write_package(out, chunks)
