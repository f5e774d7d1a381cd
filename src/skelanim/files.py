"""Safe file access: check inputs and outputs before any work, read untrusted inputs with a size
limit, and write outputs atomically.

Inputs must be regular files (a FIFO or a device could block forever or never end). Outputs must be a
file name in an existing, writable folder, and may replace only a regular file. Writes go to a temp
file in the output's folder that is renamed over the output at the end, so a reader, a crash, a
``kill -9`` or a second writer never sees a half-written file (see docs/reliability.md).
"""
from __future__ import annotations

import errno
import itertools
import os
import re
import stat
import threading
from pathlib import Path

from .errors import SkelanimError, FormatError, UsageError

# ---------------------------------------------------------------------------------------- inputs
def _refuse_mode(mode, path, expected="file"):
    if stat.S_ISDIR(mode):
        hint = ("; 'skelanim convert' and 'compress' take a folder (or a glob) and write one package per file"
                if expected == "file" else "")
        raise SkelanimError(f"is a directory, expected a {expected}{hint}", path)
    if not stat.S_ISREG(mode):
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
                else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
        raise SkelanimError(f"is {kind}, not a regular file: refused (reading it could block or never end)", path)


def check_input(path, expected="file") -> os.stat_result:
    """Refuse ``path`` unless it is an existing regular file (no FIFO, socket, device or directory).

    Checked with ``stat`` (which never blocks) before anything opens the file. Returns the stat result.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise SkelanimError("no such file", p) from None
    except NotADirectoryError:
        raise SkelanimError("no such file (a part of the path is not a folder)", p) from None
    except PermissionError:
        raise SkelanimError("permission denied", p) from None
    except OSError as e:
        raise SkelanimError(f"cannot read: {e.strerror or e}", p) from None
    _refuse_mode(st.st_mode, p, expected)
    return st


def read_input(path, max_bytes: int | None = None, expected="file") -> bytes:
    """The bytes of the regular file ``path``, opened without blocking (a FIFO swapped in after the
    check is refused too); ``max_bytes`` caps the size (FormatError past it)."""
    p = Path(path)
    check_input(p, expected)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise SkelanimError(f"cannot read: {e.strerror or e}", p) from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        _refuse_mode(st.st_mode, p, expected)
        if max_bytes is not None and st.st_size > max_bytes:
            raise FormatError(f"is {st.st_size:,} bytes, more than the {max_bytes:,} bytes skelanim reads", p)
        try:
            return f.read()
        except OSError as e:
            raise SkelanimError(f"cannot read: {e.strerror or e}", p) from None


# (kind, suffix) of the formats skelanim reads, told by their first bytes (text ones after a BOM / blanks)
_MAGICS = ((b"SKELSPU\0", ("a .spu package", ".spu")), (b"SKELCHK\0", ("a chunk file", ".chunk")),
           (b"glTF", ("a GLB (binary glTF) file", ".glb")), (b"Kaydara FBX Binary", ("a binary FBX file", ".fbx")))
_TEXT_STARTS = ((b"HIERARCHY", ("a BVH file", ".bvh")), (b"; FBX", ("an ASCII FBX file", ".fbx")),
                (b"{", ("a glTF (JSON) file", ".gltf")))


def sniff(head: bytes):
    """(kind, suffix) of the file whose first bytes are ``head``, e.g. ``("a BVH file", ".bvh")``, or
    None when they are none of skelanim's formats. Only for messages: importers go by the suffix."""
    for magic, kind in _MAGICS:
        if head.startswith(magic):
            return kind
    text = head[3:] if head.startswith(b"\xef\xbb\xbf") else head
    text = text.lstrip(b" \t\r\n")
    for start, kind in _TEXT_STARTS:
        if text[:len(start)].upper() == start:
            return kind
    return None


def read_head(path, n: int = 64) -> bytes:
    """The first ``n`` bytes of the regular file ``path`` (b"" when it cannot be read; never blocks)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return b""
    try:
        return os.read(fd, n) if stat.S_ISREG(os.fstat(fd).st_mode) else b""
    except OSError:
        return b""
    finally:
        os.close(fd)


def wrong_suffix(path, head: bytes | None = None, same=()) -> str | None:
    """The problem to say when ``path`` failed to import and its first bytes are another format's:
    ``"this is a BVH file (by its first bytes), not .glb: rename it x.bvh"``; None when they are not
    (or are a format in ``same``, suffixes its importer also reads)."""
    p = Path(path)
    kind = sniff(read_head(p) if head is None else head)
    ext = p.suffix.lower()
    if kind is None or kind[1] == ext or kind[1] in same:
        return None
    named = f"not {ext}" if ext else "named without a suffix"
    return f"this is {kind[0]} (by its first bytes), {named}: rename it {p.stem}{kind[1]}"


# ---------------------------------------------------------------------------------------- outputs
def check_suffix(path, allowed, what) -> None:
    """UsageError naming ``path`` unless its suffix is one of ``allowed`` (lower-case, with the dot)."""
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise UsageError(f"{what} writes {' or '.join(allowed)} files, not {suffix or 'a name without a suffix'}", path)


def check_output(path) -> Path:
    """Refuse ``path`` as an output unless it can be written atomically: its folder exists and is
    writable, and it is absent or a regular file (never a directory, device, FIFO or socket).

    Call it before doing the work, so that a bad ``-o`` fails at once.
    """
    p = Path(path)
    if str(path).endswith(("/", os.sep)) or p.name in ("", ".", ".."):
        raise SkelanimError("is a directory, expected an output file name", path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise SkelanimError(f"cannot write: {p.parent} is not a folder", p) from None
    except OSError as e:
        raise SkelanimError(f"cannot write: {e.strerror or e}", p) from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise SkelanimError("is a directory, expected an output file name", p)
        if not stat.S_ISREG(st.st_mode):
            raise SkelanimError("exists and is not a regular file (a device, FIFO or socket): refusing to replace it", p)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.exists():
        raise SkelanimError(f"cannot write: folder {folder} does not exist", p)
    if not folder.is_dir():
        raise SkelanimError(f"cannot write: {folder} is not a folder", p)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SkelanimError(f"cannot write: folder {folder} is not writable", p)
    return p


_counter = itertools.count()
_lock = threading.Lock()


def _temp_stem(path: Path) -> str:
    """The output's stem as its temp files spell it: a long one (the temp name adds ~30 bytes, and a
    file name has at most 255) is cut and tagged with a hash of the whole, so any valid name can be written."""
    stem = path.stem
    if len(os.fsencode(stem)) <= 180:
        return stem
    import hashlib
    return stem[:60] + "~" + hashlib.sha1(os.fsencode(stem)).hexdigest()[:12]


def _temp_path(path: Path) -> Path:
    with _lock:
        n = next(_counter)
    # keep the suffix: writers pick formats by it; pid + counter: unique per process and thread
    return path.with_name(f".{_temp_stem(path)}.{os.getpid()}-{n}.tmp{path.suffix}")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    return True


def remove_stale_temps(path) -> list[Path]:
    """Delete temp files that an earlier skelanim process killed while writing ``path`` left behind
    (``.<stem>.<pid>[-n].tmp<suffix>`` beside it, whose process no longer runs). Returns them."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    pat = re.compile(r"^\." + re.escape(_temp_stem(path)) + r"\.(\d+)(?:-\d+)?\.tmp" + re.escape(path.suffix) + "$")
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = pat.match(name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        q = folder / name
        try:
            if stat.S_ISREG(os.lstat(q).st_mode):
                q.unlink()
                removed.append(q)
        except OSError:
            pass
    return removed


def _os_error(e: OSError, path) -> SkelanimError:
    return SkelanimError(f"cannot write: {e.strerror or e}", path)


def atomic_write(path, data: bytes | None = None, writer=None, file_writer=None):
    """Write ``path`` atomically: ``data`` bytes, or ``file_writer(f)`` on a binary file object, or
    ``writer(tmp_path)`` (for libraries that need a path; the temp path keeps the output's suffix).

    The output is checked first (:func:`check_output`). ``data`` and ``file_writer`` write through an
    unnamed temp file (``O_TMPFILE``, linked in only when complete) where the OS has it, so even a
    ``kill -9`` leaves nothing behind; otherwise, and for ``writer``, a named temp file beside the
    output is used, removed on any error, SIGINT or SIGTERM (``skelanim.cli`` turns SIGTERM into an
    exception), and temps of killed processes are removed by the next write to the same output.
    Raises SkelanimError when the output cannot be written.
    """
    path = Path(path)
    check_output(path)
    remove_stale_temps(path)
    if writer is None:
        fill = file_writer if file_writer is not None else (lambda f: f.write(data))
        if _write_unnamed(path, fill):
            return
        writer = lambda tmp: _fill_named(tmp, fill)
    tmp = _temp_path(path)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        _discard(tmp)
        if isinstance(e, OSError):
            raise _os_error(e, path) from None
        raise


def _discard(tmp):
    """Remove the temporary file tmp (a Path, or None: nothing to remove) after a failed write, if it is there."""
    if tmp is not None:
        try:
            tmp.unlink()
        except OSError:
            pass


def _fill_named(tmp, fill):
    with open(tmp, "xb") as f:
        fill(f)
        f.flush()
        os.fsync(f.fileno())


_TMPFILE_OK = [hasattr(os, "O_TMPFILE") and os.path.isdir("/proc/self/fd")]


def _link_fd(fd: int, dest: Path):
    """linkat(fd's /proc link, dest, AT_SYMLINK_FOLLOW). Python calls plain link() (which does not
    follow the /proc magic link) unless a dir_fd is given, so one is."""
    proc = os.open("/proc/self/fd", os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.link(str(fd), dest, src_dir_fd=proc, follow_symlinks=True)
    finally:
        os.close(proc)


def _write_unnamed(path: Path, fill) -> bool:
    """Write through an O_TMPFILE file; False when the OS or file system lacks it (then nothing was done)."""
    if not _TMPFILE_OK[0]:
        return False
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd = os.open(folder, os.O_TMPFILE | os.O_WRONLY | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as e:
        if e.errno in (errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL):   # no O_TMPFILE here: named temp
            return False
        raise _os_error(e, path) from None
    tmp = None
    try:
        with os.fdopen(fd, "wb", closefd=False) as f:
            fill(f)
            f.flush()
            os.fsync(fd)
        tmp = _temp_path(path)
        _link_fd(fd, tmp)                         # names the complete file
        os.replace(tmp, path)
        tmp = None
    except BaseException as e:
        _discard(tmp)
        if isinstance(e, OSError):
            raise _os_error(e, path) from None
        raise
    finally:
        os.close(fd)
    return True
