#!/usr/bin/env python3
"""Build the API reference (HTML, from the docstrings) with pdoc: ``python tools/build_api_docs.py``.

Writes ``docs/api/`` (or ``-o DIR``); open ``docs/api/skelanim.html``. The pages are generated, not
committed (they would go stale with every docstring change): CI builds them in
``tests/test_cli_craft.py::test_api_reference_builds``. pdoc is in the ``test`` extra.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ["skelanim", "skelanim.playback", "skelanim.runtime", "skelanim.offline", "skelanim.package",
           "skelanim.compress", "skelanim.batch", "skelanim.gpu", "skelanim.render", "skelanim.tensor"]


def build(out: Path) -> list[Path]:
    try:
        import pdoc
    except ImportError:
        raise SystemExit("pdoc is not installed: pip install -e '.[test]' (or pip install pdoc)")
    sys.path.insert(0, str(ROOT / "src"))
    mods = [m for m in MODULES if m != "skelanim.tensor" or importlib.util.find_spec("torch") is not None]
    pdoc.render.configure(docformat="restructuredtext", show_source=False,
                          footer_text="skelanim API reference (generated from the docstrings)")
    out.mkdir(parents=True, exist_ok=True)
    import warnings
    with warnings.catch_warnings():      # pdoc cannot resolve some string annotations: harmless
        warnings.simplefilter("ignore")
        pdoc.pdoc(*mods, output_directory=out)
    return sorted(out.rglob("*.html"))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "api"), help="output folder (default docs/api)")
    a = p.parse_args(argv)
    pages = build(Path(a.output))
    print(f"wrote {len(pages)} pages to {a.output} (start at {Path(a.output) / 'skelanim.html'})")


if __name__ == "__main__":
    main()
