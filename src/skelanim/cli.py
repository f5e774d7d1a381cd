"""The ``skelanim`` command line: the parser and main(); its arguments' value types are :mod:`skelanim.cli_args`,
the commands' handlers load lazily. Every SkelanimError prints one line and exits 2 (``--debug``: traceback)."""
from __future__ import annotations

import argparse
import errno
import re
import sys

from .cli_args import (_BonesAction, _bytes, _chunk_type, _degrees, _file_or_stdout, _floats, _folder,
                       _jobs, _nonneg, _number, _order, _png, _positive, _size, _unit_cm)
from .errors import SkelanimError


# ---------------------------------------------------------------------------------------- commands

def _lazy(module, name):
    """A command handler that imports ``module`` (relative to skelanim) only when the command runs,
    so that ``skelanim info`` does not pay for the renderer, the compressor or the exporters."""
    def run(a):
        from importlib import import_module
        return getattr(import_module(module, __package__), name)(a)
    run.__name__ = run.__qualname__ = name
    return run


cmd_info = _lazy(".info", "info_command")
cmd_bake = _lazy(".commands", "bake_command")
cmd_bench = _lazy(".commands", "bench_command")
cmd_warmup = _lazy(".commands", "warmup_command")
cmd_convert = _lazy(".commands", "convert_command")
cmd_export = _lazy(".commands", "export_command")
cmd_retarget = _lazy(".commands", "retarget_command")
cmd_chunk = _lazy(".package.commands", "chunk_command")
cmd_pack = _lazy(".package.commands", "pack_command")
cmd_extract = _lazy(".package.commands", "extract_command")
cmd_ls = _lazy(".package.commands", "ls_command")
cmd_demo = _lazy(".render.commands", "demo")
cmd_render = _lazy(".render.commands", "render")
cmd_view = _lazy(".render.viewer", "view")


def cmd_compress(a):
    from .batch import is_batch_input
    if a.input != "builtin" and is_batch_input(a.input):
        from .commands import batch_command
        batch_command(a, compress=True)
        return
    from .compress.commands import compress_command
    compress_command(a)


# ---------------------------------------------------------------------------------------- parser
def _global_options(parser, top):
    """--debug, -q, -v: accepted before or after the command (SUPPRESS: a later spelling does not
    reset an earlier one)."""
    d = (lambda v: v) if top else (lambda v: argparse.SUPPRESS)
    parser.add_argument("--debug", action="store_true", default=d(False),
                        help="show the full traceback of an error")
    parser.add_argument("-q", "--quiet", action="store_true", default=d(False),
                        help="no status lines or progress bars on stderr (results and --json still print)")
    parser.add_argument("-v", "--verbose", action="count", default=d(0), help="more detail on stderr")


class _Parser(argparse.ArgumentParser):
    """argparse with the project's error format: ``skelanim: error: <problem>`` and a one-line hint
    naming the ``--help`` of the command that was given (exit 2, no usage block, no traceback).
    Sub-command parsers are of this class too (``add_parser`` takes the parent's class)."""

    def parse_known_args(self, args=None, namespace=None):
        a, extras = super().parse_known_args(args, namespace)
        if extras and self._subparsers is not None:
            # an option the sub-command does not know: said by the sub-command's parser, so the hint
            # names `skelanim <command> --help` rather than the top-level one
            sp = _subparsers_of(self).get(getattr(a, "command", None), self)
            sp.error(f"unrecognized argument{'s' if len(extras) > 1 else ''}: {' '.join(extras)}")
        return a, extras

    def error(self, message):
        choices = _subparsers_of(self)
        if choices and message.startswith("argument COMMAND: invalid choice:"):
            import difflib
            m = re.match(r"argument COMMAND: invalid choice: '([^']*)'", message)
            close = difflib.get_close_matches(m.group(1), list(choices), n=2) if m else []
            message = (f"unknown command {m.group(1)!r}" if m else message.split(" (choose")[0]) + \
                (f"; did you mean {' or '.join(map(repr, close))}?" if close else "") + \
                f" (commands: {', '.join(choices)})"
        elif message == "the following arguments are required: COMMAND":
            message = f"no command given (commands: {', '.join(choices)})"
        self.exit(2, f"skelanim: error: {message}\nskelanim: try '{self.prog} --help' for the options\n")


def _subparsers_of(parser):
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            return act.choices
    return {}


def build_parser():
    from . import __version__
    p = _Parser(prog="skelanim", description="Skeletal animation: convert, sample, skin, compress, render.")
    p.add_argument("--version", action="version", version=f"skelanim {__version__}",
                   help="print the version and exit")
    _global_options(p, top=True)
    p.add_argument("--allow-dir", action="append", default=[], metavar="DIR", type=_folder,
                   help="a folder besides the asset's own that glTF buffer/image URIs and FBX texture "
                        "file names may point into (repeatable)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _sub = sub.add_parser

    def add(name, **kw):
        sp = _sub(name, **kw)
        _global_options(sp, top=False)
        return sp

    def inp(sp):
        sp.add_argument("input", nargs="?", default="builtin",
                        help="builtin (default), or a .fbx, .gltf, .glb, .bvh or .spu file")

    def output(sp, required=True, default=None, what="output file", alias=(), stdout=False):
        sp.add_argument("-o", "--output", *alias, dest="output", required=required, default=default,
                        metavar="FILE", help=what + (f" (default {default})" if default else "")
                        + ("; - writes them to standard output" if stdout else ""),
                        **({"type": _file_or_stdout} if stdout else {}))

    CLIP = "a clip by name or index (0 = the first, -1 = the last; default: the first clip)"

    s = add("info", help="joints, hierarchy, clips and skin of a file")
    inp(s); s.add_argument("--json", action="store_true", help="print the information as JSON on stdout")
    s.add_argument("--tree", action="store_true", help="print the joint hierarchy, indented")
    s.add_argument("--fps", type=_positive, help="resample every clip at this rate (frames per second): keys every 1/fps and a last key at the clip's end, so durations and loops are kept")
    s.set_defaults(fn=cmd_info)

    s = add("bake", help="world matrices and skinned vertices of a clip to .npz")
    inp(s); s.add_argument("--clip", metavar="NAME|INDEX", help=CLIP)
    s.add_argument("--fps", type=_positive, help="sample at this rate (default: the clip's own key times; with --duration, its key rate)")
    s.add_argument("--times", type=_floats, metavar="T1,T2,...",
                   help="sample at these times in seconds, in increasing order (negative ones as --times=-1,0); "
                        "a time before 0 or past the clip's end is played as --loop says (once: held, with a warning)")
    s.add_argument("--duration", type=_nonneg, metavar="SECONDS",
                   help="sample this long (default: the clip's duration; past its end: as --loop says)")
    s.add_argument("--backend", choices=["cpu", "gpu"], default="cpu", help="where poses and vertices are computed")
    s.add_argument("--skinning", choices=["auto", "lbs", "dqs"], default="auto",
                   help="auto: as the source asks (linear, dual-quaternion or blended); or force linear blend / dual-quaternion")
    s.add_argument("--loop", choices=["once", "repeat", "pingpong"], default="once",
                   help="times outside the clip: hold its first or last frame (once; said with a warning), "
                        "play on (repeat: they wrap around) or back and forth (pingpong)")
    s.add_argument("--root-motion", choices=["keep", "extract", "apply"], default="keep",
                   help="the root's horizontal travel and heading: as authored (keep), removed (extract: in "
                        "place), or integrated across loops (apply: walks on without snapping back)")
    s.add_argument("--root", help="root-motion joint (default: detected)")
    s.add_argument("--max-memory", type=_bytes, metavar="SIZE",
                   help="refuse a bake estimated to need more memory than this (e.g. 4G, 500M; none or 0: no limit; "
                        "default $SKELANIM_MAX_MEMORY, else half of the available memory)")
    output(s, what="the .npz file to write", alias=("--out",))
    s.set_defaults(fn=cmd_bake)

    s = add("bench", help="timings per stage (table or --json)")
    s.add_argument("--json", action="store_true", help="print the rows as JSON")
    s.add_argument("--quick", action="store_true", help="fewer repeats and smaller sizes (a smoke run)")
    s.add_argument("--backend", choices=["cpu", "gpu", "all"], default="cpu", help="which rows to run")
    s.add_argument("--thread-wait", choices=["sleep", "brief", "spin"], default=None,
                   help="how idle kernel threads wait (default $SKELANIM_THREAD_WAIT, else brief: a short spin, then "
                        "sleep; sleep is the safest on a busy shared machine, spin the fastest on one the program has "
                        "to itself; see docs/performance.md)")
    s.set_defaults(fn=cmd_bench)

    s = add("warmup", help="compile the Numba kernels into the on-disk cache now (e.g. after installing)")
    s.add_argument("--json", action="store_true", help="print what was loaded and compiled as JSON")
    s.set_defaults(fn=cmd_warmup)

    def comp_opts(sp, compress=False):
        neither = ("; with neither -t nor --max-error every frame is kept and quantized within 0.01 cm"
                   if compress else "; either one compresses the clips (neither: stored dense)")
        sp.add_argument("-t", type=_degrees, default=None, metavar="DEG",
                        help="dropped-keyframe threshold in degrees, 0..180 (0 keeps every frame)" + neither)
        sp.add_argument("--max-error", type=_positive, default=None, metavar="CM",
                        help="error budget in cm: pick settings so the measured error stays under it"
                             + (" (default 0.01, ACL's)" if compress else ""))
        sp.add_argument("--unit-cm", type=_unit_cm, default=None, metavar="CM",
                        help="centimetres per unit of the input file (default: the file's own unit; BVH has none: "
                             "1 cm assumed, with a warning)")
        sp.add_argument("--report", action="store_true",
                        help="accepted for symmetry with convert: compress always prints the table per clip and the "
                             "package's bytes by chunk" if compress else
                             "print a table per compressed clip and the package's bytes by chunk")

    def unit_opts(sp, default_units="m", unit_cm=False, default_up="y"):
        sp.add_argument("--units", choices=["m", "cm", "mm", "file"], default=default_units,
                        help="rescale the whole asset to this length unit (file: keep the file's)"
                             + (f"; default {default_units}" if default_units else "; default m (.glb), cm (.bvh)"))
        sp.add_argument("--up", choices=["y", "z", "file"], default=default_up,
                        help=f"up axis of the result (default {default_up})")
        if unit_cm:
            sp.add_argument("--unit-cm", type=_unit_cm, default=None, metavar="CM",
                            help="centimetres per unit of the input file (BVH has no unit field: 1 cm assumed, with a warning)")

    def batch_opts(sp):
        sp.add_argument("--jobs", "-j", type=_jobs, default=None, metavar="N",
                        help="folders: files converted at once, in a process pool (default: every core)")
        sp.add_argument("--scheduler", metavar="ADDRESS",
                        help="folders: run on this dask.distributed scheduler (tcp://host:8786; pip install 'skelanim[dask]')")
        sp.add_argument("--force", action="store_true", help="folders: redo outputs that are newer than their inputs")

    s = add("convert", help="write skeleton, clips, skin and mesh into one .spu package (or a folder of them)")
    s.add_argument("input", help="a .fbx, .gltf, .glb, .bvh or .spu file, builtin, or a folder / glob of them")
    output(s, what="the .spu package to write (a folder for a folder or glob input)")
    s.add_argument("--fps", type=_positive, help="resample every clip at this rate (frames per second): keys every 1/fps and a last key at the clip's end, so durations and loops are kept")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX",
                   help="keep only this clip (by name or index; repeat for several)")
    # packages are in metres, +Y up unless asked (glTF's convention; the file's own units kept in META)
    comp_opts(s); unit_opts(s); batch_opts(s)
    s.add_argument("--json", action="store_true", help="folders: print the summary as JSON on stdout")
    s.add_argument("--plot", metavar="PNG", type=_png, help="folders: histograms of the clips' ratios and errors")
    s.set_defaults(fn=cmd_convert)

    s = add("export", help="write a file as glTF 2.0 binary (.glb) or BVH (.bvh)")
    inp(s); output(s, what="the .glb or .bvh file to write")
    s.add_argument("--fps", type=_positive, help="resample every clip at this rate (frames per second): keys every 1/fps and a last key at the clip's end, so durations and loops are kept")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX", help="keep only this clip (repeatable)")
    s.add_argument("--order", type=_order, default=None, help="BVH rotation order, a permutation of XYZ (default ZXY; "
                                                                 "a .bvh output only)")
    s.add_argument("--root-motion", choices=["keep", "extract"], default="keep",
                   help="the root's travel as authored (keep) or removed, in place (extract), for engines that drive it")
    unit_opts(s, None, unit_cm=True)
    s.set_defaults(fn=cmd_export)

    s = add("compress", help="compress clips into a package and measure the error (or a folder of files)")
    s.add_argument("input", nargs="?", default="builtin",
                   help="builtin (default), a .fbx, .gltf, .glb, .bvh or .spu file, or a folder / glob of them")
    output(s, what="the .spu package to write (a folder for a folder or glob input)"); comp_opts(s, compress=True); batch_opts(s)
    unit_opts(s)
    s.add_argument("--json", action="store_true", help="print the per-clip results (folders: the summary) as JSON on stdout")
    s.add_argument("--plot", metavar="PNG", type=_png,
                   help="draw the error per frame and the kept keys (folders: histograms of ratios and errors) to this PNG")
    s.set_defaults(fn=cmd_compress)

    s = add("retarget", help="put SOURCE's clips on the skeleton of --to TARGET (.spu or .glb)")
    s.add_argument("source", help="the file whose clips are retargeted (any input)")
    s.add_argument("--to", required=True, metavar="TARGET", help="the target character (any input)")
    s.add_argument("--map", help='JSON joint map {"target joint": "source joint"} (overrides the automatic map)')
    output(s, what="the .spu or .glb file to write")
    s.add_argument("--clip", action="append", metavar="NAME|INDEX", help="retarget only this clip (repeatable)")
    s.add_argument("--fps", type=_positive, help="resample the source's clips at this rate (frames per second)")
    s.add_argument("--report", action="store_true", help="print the joint map")
    s.add_argument("--json", action="store_true", help="print the joint map as JSON")
    s.add_argument("--ik-feet", action="store_true",
                   help="two-bone IK on the legs: ankles where the source's are relative to the hips (scaled)")
    s.set_defaults(fn=cmd_retarget)

    s = add("chunk", help="wrap a raw file into a typed chunk (VODKA)")
    s.add_argument("rawfile", help="the file whose bytes become the payload")
    s.add_argument("--type", required=True, type=_chunk_type,
                   help="chunk type: exactly 4 printable ASCII characters, no spaces (e.g. SKEL, USER)")
    s.add_argument("--name", required=True, help="chunk name")
    output(s, what="the .chunk file to write")
    s.set_defaults(fn=cmd_chunk)

    s = add("pack", help="pack chunk files into one .spu package (LIU)")
    s.add_argument("chunks", nargs="+", help="the .chunk files, in order")
    output(s, what="the .spu package to write")
    s.set_defaults(fn=cmd_pack)

    s = add("extract", help="write one chunk's payload bytes (eat)")
    s.add_argument("package", help="a .spu package")
    s.add_argument("--type", required=True, help="chunk type (e.g. SKEL, CLIP)")
    s.add_argument("--name", required=True, help="chunk name")
    output(s, what="where to write the payload bytes", stdout=True)
    s.set_defaults(fn=cmd_extract)

    s = add("ls", help="list the chunks of a package")
    s.add_argument("package", help="a .spu package"); s.add_argument("--json", action="store_true", help="print the chunks as JSON")
    s.add_argument("--verify", action="store_true", help="also check every payload's CRC-32")
    s.set_defaults(fn=cmd_ls)

    def render_opts(sp):
        sp.add_argument("--size", type=_size, default=(640, 480), metavar="WxH", help="image size in pixels (default 640x480)")
        sp.add_argument("--fps", type=_positive, default=None,
                        help="frames per second of a GIF/MP4 (default: the clip's own key times, 30 for the demo)")
        sp.add_argument("--backend", choices=["cpu", "gpu"], default="cpu", help="where poses are computed")
        sp.add_argument("--skinning", choices=["auto", "lbs", "dqs"], default="auto",
                        help="vertex shader: auto (the default) skins as each skin asks (linear, dual-quaternion, or "
                             "Maya's per-vertex blend of the two), as bake does; lbs / dqs force linear blend / dual-quaternion")
        sp.add_argument("--root-motion", choices=["keep", "extract", "apply"], default=None,
                        help="the root's travel: as authored (keep), in place (extract) or integrated (apply: "
                             "walks on, the camera follows); default keep (demo: apply)")
        sp.add_argument("--fixed-camera", action="store_true", help="with root motion: a fixed camera, no follow")
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--bones", dest="show", nargs="?", action=_BonesAction, metavar="all",
                       help="draw the bones only (--bones all: also helper and leaf joints no vertex uses)")
        sp.set_defaults(all_bones=False)
        g.add_argument("--skin", dest="show", action="store_const", const="skin", help="draw the skin only")
        g.add_argument("--both", dest="show", action="store_const", const="both", help="skin and bones (the default)")

    s = add("demo", help="render the built-in character through its clips to a video")
    output(s, required=False, default="skelanim-demo.mp4", what="the video to write (.mp4 or .gif)"); render_opts(s)
    s.add_argument("input", nargs="?", default="builtin", help="builtin (default), or a file whose clips to play")
    s.add_argument("--crossfade", type=_nonneg, default=0.5, metavar="SECONDS", help="cross-fade length (default 0.5)")
    s.set_defaults(fn=cmd_demo)

    s = add("render", help="render a file's clip(s) to .png, .gif or .mp4")
    inp(s); s.add_argument("--clip", metavar="NAME|INDEX", help=CLIP)
    s.add_argument("--then", action="append", default=[], metavar="NAME|INDEX",
                   help="cross-fade to this clip next (repeat for several)")
    s.add_argument("--crossfade", type=_nonneg, default=0.5, metavar="SECONDS",
                   help="cross-fade length between clips (default 0.5)")
    s.add_argument("--smooth", action="store_true", help="ordinary cross-fade (both clips play)")
    s.add_argument("--time", type=_number, default=0.0, metavar="SECONDS",
                   help="start time in the first clip (a PNG shows this instant; default 0); the clip loops, so a "
                        "time before 0 or past its end wraps into it (said with a warning)")
    length = s.add_mutually_exclusive_group()
    length.add_argument("--duration", type=_positive, metavar="SECONDS",
                        help="length of a GIF/MP4 (default: one cycle of each clip, times --loops); a PNG is one "
                             "frame: --duration, --loops and --fps do not apply to it (a warning)")
    length.add_argument("--loops", type=_jobs, default=1, metavar="N",
                        help="cycles of a looping clip in a GIF/MP4 (default 1; instead of --duration)")
    output(s, what="the image or video to write (.png, .gif or .mp4)"); render_opts(s)
    s.add_argument("--beside", metavar="TARGET",
                   help="draw TARGET (e.g. a retargeted result) to the right, at the same times, of the clips of the same "
                        "names (matched as --clip matches; one it lacks: its first clip, with a warning); each panel "
                        "is titled with its file")
    s.add_argument("--max-memory", type=_bytes, metavar="SIZE",
                   help="refuse a GIF/MP4 estimated to need more memory than this (its frames are held until "
                        "written; e.g. 4G; none or 0: no limit; default $SKELANIM_MAX_MEMORY, else half of the available memory)")
    s.set_defaults(fn=cmd_render)

    s = add("view", help="interactive window: C next clip, Space pause, R reverse, +/- speed, B bones, H help")
    inp(s); s.add_argument("--size", type=_size, default=(960, 720), metavar="WxH", help="window size in pixels (default 960x720)")
    s.add_argument("--root-motion", choices=["keep", "apply"], default="keep", help="start with root motion (M toggles)")
    s.add_argument("--fixed-camera", action="store_true", help="do not follow the character (root motion)")
    s.add_argument("--skinning", choices=["auto", "lbs", "dqs"], default="auto",
                   help="vertex shader: auto (the default) skins as each skin asks, as render and bake do; "
                        "lbs / dqs force linear blend / dual-quaternion")
    s.set_defaults(fn=cmd_view)
    return p


# ---------------------------------------------------------------------------------------- errors
_INPUT_ATTRS = ("input", "package", "rawfile", "chunks", "source", "to", "beside")     # the first one set is the subject
_OUTPUT_ATTRS = ("output", "out", "o", "plot")
# Python module -> what to install when it is missing
_PIP_NAMES = {"moderngl": "moderngl", "glfw": "glfw", "imageio": "imageio imageio-ffmpeg",
              "imageio_ffmpeg": "imageio-ffmpeg", "PIL": "pillow", "numba": "numba", "ufbx": "ufbx",
              "pygltflib": "pygltflib", "numpy": "numpy", "glcontext": "glcontext"}


class Terminated(BaseException):
    """SIGTERM / SIGHUP: unwinds like Ctrl-C so atomic writes remove their temp files."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum, frame):
    raise Terminated(signum)


def _install_signal_handlers():
    import signal
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            try:
                if signal.getsignal(sig) in (signal.SIG_DFL, None):
                    signal.signal(sig, _on_signal)
            except (ValueError, OSError):   # not the main thread
                pass


def _precheck(a):
    """Refuse bad inputs (missing, directory, FIFO, device) and outputs (directory, missing or
    read-only folder, non-regular file) before any work is done."""
    from .files import check_input, check_output
    if a.command in ("convert", "compress"):
        from .batch import is_batch_input
        if a.input != "builtin" and is_batch_input(a.input):
            return              # a folder or glob: skelanim.batch checks the folders and each file
    for attr in _INPUT_ATTRS:
        v = getattr(a, attr, None)
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, str) and x != "builtin":
                check_input(x)
    for attr in _OUTPUT_ATTRS:
        v = getattr(a, attr, None)
        if isinstance(v, str) and v:
            check_output(v)


def _subject(a):
    for attr in _INPUT_ATTRS:
        v = getattr(a, attr, None)
        if isinstance(v, str):
            return v
    return f"skelanim {a.command}"


def _missing_dependency(e: ImportError, a) -> str:
    mod = (e.name or "").split(".")[0]
    if mod:
        pip = _PIP_NAMES.get(mod, mod)
        return (f"skelanim {a.command}: needs the Python package {mod!r}, which is not installed: "
                f"pip install {pip}")
    # a Python package is there but its system library is not (glfw, moderngl's libGL / libEGL)
    return (f"skelanim {a.command}: a system library is missing ({e}); on Debian: "
            f"apt-get install libglfw3 libegl1 libgl1 libgl1-mesa-dri")


def _quiet_stdout():
    """After EPIPE: point stdout at /dev/null so that the flush at exit does not fail again."""
    import os
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None):
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["help"]:                   # `skelanim help [COMMAND]`, as git and pip have it
        argv = [*argv[1:2], "--help"]
    try:
        a = parser.parse_args(argv)
    except SystemExit as e:               # --help, --version (0) and usage errors (2): return the code
        return e.code if isinstance(e.code, int) else 2
    from . import console
    console.set_level(a.quiet, a.verbose)
    _install_signal_handlers()
    if getattr(a, "allow_dir", None):
        import os
        from .offline.gltf_checks import ENV_ALLOW
        os.environ[ENV_ALLOW] = os.pathsep.join([*a.allow_dir, os.environ.get(ENV_ALLOW, "")]).rstrip(os.pathsep)
    import warnings
    with warnings.catch_warnings():         # restores Python's own display when main returns
        if not a.debug:
            warnings.showwarning = _show_warning
        return _run(a)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A Python warning raised while a command runs, said as ``skelanim: warning: <message>`` (the
    messages name their file) rather than Python's ``path.py:59: UserWarning: ...`` and source line;
    silent with ``-q``, like the other status lines; ``--debug`` keeps Python's display."""
    from .console import say
    kind = "" if issubclass(category, UserWarning) else f"{category.__name__}: "
    say(f"skelanim: warning: {kind}{message}")


_STDOUT_ERRNOS = {getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EIO") if hasattr(errno, n)}


def _run(a):
    try:
        _precheck(a)
        a.fn(a)
        sys.stdout.flush()
    except SkelanimError as e:
        if a.debug:
            raise
        # an error about no one file (a joint, a clip, an option's value) is about the command's input
        print(f"skelanim: error: {e if e.path else f'{_subject(a)}: {e.problem}'}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("skelanim: interrupted", file=sys.stderr)
        return 130
    except Terminated as t:
        return 128 + t.signum
    except BrokenPipeError:                 # `skelanim info X --json | head -1`: stop quietly
        _quiet_stdout()
        return 141
    except ImportError as e:
        if a.debug:
            raise
        print(f"skelanim: error: {_missing_dependency(e, a)}", file=sys.stderr)
        return 2
    except MemoryError:
        if a.debug:
            raise
        print(f"skelanim: error: {_subject(a)}: out of memory", file=sys.stderr)
        return 2
    except OSError as e:
        if a.debug:
            raise
        where, what = (e.filename if e.filename is not None else _subject(a)), (e.strerror or e)
        if e.filename is None and e.errno in _STDOUT_ERRNOS:     # files are written through atomic_write,
            _quiet_stdout()                  # which names them: this is `info --json > full-disk/x.json`
            where, what = "<stdout>", f"cannot write: {what}"
        print(f"skelanim: error: {where}: {what}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - a bug: one line, a distinct exit code, --debug for the traceback
        if a.debug:
            raise
        print(f"skelanim: error: {_subject(a)}: internal error ({type(e).__name__}: {str(e)[:200]}); "
              f"this is a bug in skelanim, --debug shows the traceback", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
