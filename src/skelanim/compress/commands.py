"""``skelanim compress``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from .codec import compress_asset
from .report import print_reports, rows, plot, print_package, package_breakdown
from .settings import CompressionSettings


def compress_command(a):
    from ..io import load
    from ..package.assets import save_package
    from ..commands import normalize_cli, _check_output, folder_only
    _check_output(a.input, a.output, (".spu",), "compress")      # as convert: a .spu, not its own input
    folder_only(a, ("jobs", "scheduler", "force"))
    # metres, +Y up unless --units / --up say (as convert); --unit-cm tells the file's unit, so the
    # normalized asset knows it and errors are in real centimetres
    asset = normalize_cli(load(None if a.input == "builtin" else a.input), a.units, a.up, a.unit_cm)
    settings = CompressionSettings.from_cli(a.t, a.max_error, None, asset)
    from ..console import say
    out_asset, reports = compress_asset(asset, settings, progress=say)
    for r, c in zip(reports, out_asset.clips):
        r["keys"] = c.keys.tolist()
    save_package(out_asset, a.output)
    size = Path(a.output).stat().st_size
    raw = sum(r["raw_bytes"] for r in reports)
    comp = sum(r["bytes"] for r in reports)
    if a.json:
        print(json.dumps({"package_bytes": size, "package_ratio": raw / size, "clips_ratio": raw / max(comp, 1),
                          "clips_raw_bytes": raw, "clips_bytes": comp, "chunks": package_breakdown(a.output),
                          "clips": rows(reports)}, indent=1))
    elif not reports:                  # a static model: no table of no clips, no "stored dense" advice
        say(f"skelanim: warning: {a.input}: no clips to compress (a model without animation); "
            f"{a.output} holds its skeleton and meshes")
    else:
        print_reports(reports)
        print_package(a.output, reports)
    if a.plot:
        plot(reports, a.plot, durations=[c.duration for c in out_asset.clips])
        say(f"wrote plot {Path(a.plot).resolve()}")
