"""``skelanim chunk``, ``pack``, ``extract`` and ``ls``: the .spu package's chunks by hand."""
from __future__ import annotations

import json

from ..console import plural, say, shown


def chunk_command(a):
    """Wrap the bytes of ``a.rawfile`` into one typed chunk file ``a.output``."""
    from .format import make_chunk_file
    from ..files import atomic_write, read_input
    from pathlib import Path
    if Path(a.output).suffix.lower() == ".spu":      # a chunk file is not a package: say so, not at `info`
        from ..errors import UsageError
        raise UsageError("chunk writes one chunk file, not a package: name it .chunk, then "
                         "'skelanim pack X.chunk ... -o P.spu'", a.output)
    from ..commands import refuse_overwriting
    refuse_overwriting(a.rawfile, a.output)
    atomic_write(a.output, make_chunk_file(a.type, a.name, read_input(a.rawfile)))
    say(f"wrote {a.output}")


def pack_command(a):
    """Pack the chunk files ``a.chunks``, in order, into the package ``a.output``."""
    from .format import pack_chunk_files
    from ..commands import _check_output
    _check_output(None, a.output, (".spu",), "pack")
    pack_chunk_files(a.chunks, a.output)
    say(f"wrote {a.output}: {plural(len(a.chunks), 'chunk')}")


def extract_command(a):
    """Write the payload of chunk (``a.type``, ``a.name``) of ``a.package`` to ``a.output`` (``-`` or
    None: to standard output, as its bytes)."""
    import sys
    from .format import Package
    from ..commands import refuse_overwriting
    from ..files import atomic_write
    if a.output not in (None, "-"):
        refuse_overwriting(a.package, a.output, "the package")
    with Package.open(a.package) as pkg:
        data = bytes(pkg.extract(a.type, a.name))
    if a.output in (None, "-"):
        sys.stdout.flush()
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
        say(f"wrote {len(data)} bytes to standard output")
        return
    atomic_write(a.output, data)
    say(f"wrote {a.output}: {len(data)} bytes")


def ls_command(a):
    """List the chunks of ``a.package`` (``a.verify``: check every CRC-32 first)."""
    from .format import Package
    with Package.open(a.package) as pkg:
        if a.verify:
            pkg.verify()
        rows = [{"type": e.type, "name": e.name, "size": e.length, "checksum": f"{e.checksum:08x}",
                 "offset": e.offset} for e in pkg.entries]
        ver = pkg.version
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{a.package}: .spu version {ver}, {len(rows)} chunks" + (", checksums verified" if a.verify else ""))
    for r in rows:
        print(f"  {shown(r['type']):4}  {r['size']:>10}  {r['checksum']}  {shown(r['name'])}")
