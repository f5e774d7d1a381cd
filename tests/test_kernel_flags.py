"""Numba compiles a kernel called from another kernel with the caller's options for every option the
callee leaves unset (fastmath among them), and skelanim's on-disk cache keeps one machine code per
signature, whichever caller compiled it first. A kernel meant to be exact (IEEE arithmetic, the bits
of a NumPy formula or of another measurement) that a fastmath kernel calls must therefore say
``fastmath=False``; else its results depend on which caller ran first (the encoder's ``joint_error``,
called from the search's fastmath kernels, differed from the error measure by 7e-10 on a double
eigenvalue this way). This test reads the sources: every call from a fastmath kernel to a kernel
that does not set fastmath is a failure."""
import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "skelanim"
_DECO = re.compile(r"^(\w+) = njit\(([^)]*)\)", re.M)
_KERNEL = re.compile(r"^@(\w+)(?:\(([^)]*)\))?\ndef (\w+)\(.*?(?=^@|^def |^class |\Z)", re.M | re.S)


def _kernels():
    """(file, name, options text, body) of every kernel defined with skelanim's njit."""
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text()
        decos = dict(_DECO.findall(text))
        for m in _KERNEL.finditer(text):
            deco, args, name = m.group(1), m.group(2), m.group(3)
            opts = decos.get(deco, args if deco == "njit" else None)
            if opts is not None:
                yield path.relative_to(SRC).as_posix(), name, opts, m.group(0)


def test_fastmath_kernels_call_no_kernel_that_leaves_fastmath_unset():
    kernels = list(_kernels())
    assert len(kernels) > 100          # the scan sees the kernels (a broken pattern would pass vacuously)
    unset = {name: f for f, name, opts, _ in kernels if "fastmath" not in opts}
    bad = [f"{f}:{name} calls {callee} ({unset[callee]})"
           for f, name, opts, body in kernels if "fastmath=True" in opts
           for callee in unset if callee != name and re.search(r"\b" + callee + r"\(", body)]
    assert bad == []
