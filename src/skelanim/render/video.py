"""Write frames to PNG, GIF or MP4 (imageio + imageio-ffmpeg's bundled ffmpeg), atomically."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UsageError, MissingDependencyError

FORMATS = (".png", ".gif", ".mp4")


def check_output(path):
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise UsageError(f"output must end in {', '.join(FORMATS)}", path)
    return ext


def caption(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw
    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    d.rectangle([0, 0, im.width, 18], fill=(0, 0, 0))
    d.text((6, 3), text, fill=(235, 235, 235))
    return np.asarray(im)


class _Ticking(list):
    """The frames, ticking ``bar`` as each is taken: PIL's GIF writer converts (quantizes) the frames
    as it iterates over them, the bulk of its time."""

    def __init__(self, items, bar):
        super().__init__(items)
        self._bar = bar

    def __iter__(self):
        for x in super().__iter__():
            yield x
            self._bar.update()


def write(path, frames, fps):
    """Write ``frames`` (H, W, 3) uint8 to a .png (the first), .gif or .mp4 at ``fps``, atomically. A
    GIF/MP4's encoding is a progress bar of its own on a terminal (``encode``; not with ``-q``): it
    takes about as long as the drawing, whose bar is gone by then."""
    from ..console import Progress
    from ..files import atomic_write
    ext = check_output(path)
    frames = list(frames)
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise MissingDependencyError("writing images needs imageio: pip install 'skelanim[render]'") from None

    def writer(tmp):
        from PIL import Image
        if ext == ".png":
            Image.fromarray(frames[0]).save(tmp, format="PNG")
        elif ext == ".gif":
            # GIF delays are in 10 ms steps: round the running total, so the whole loop keeps its length
            edges = np.round(np.arange(len(frames) + 1) * (100.0 / fps)) * 10
            delays = np.diff(edges).tolist()
            # PIL itself (as imageio's pillow plugin calls it, the same bytes): imageio retries a
            # failed save (a full disk) when the plugin is collected, printing a second traceback
            ims = [Image.fromarray(f) for f in frames]
            with Progress(len(ims) if len(ims) > 1 else 0, "encode", unit="frame") as bar:
                bar.update()                                # the first frame is PIL's own
                more = dict(save_all=True, append_images=_Ticking(ims[1:], bar)) if len(ims) > 1 else {}
                ims[0].save(tmp, format="GIF", duration=delays if len(ims) > 1 else delays[0], loop=0, **more)
        else:
            # yuv420p needs even sides: an odd side gets its last row / column repeated here (imageio
            # would resize every frame to a multiple of its macro block, printing a warning even with -q)
            w = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                   macro_block_size=1, pixelformat="yuv420p", ffmpeg_log_level="quiet")
            broken = False
            try:
                with Progress(len(frames), "encode", unit="frame") as bar:
                    for f in frames:
                        w.append_data(_even(f))
                        bar.update()
            except OSError:         # ffmpeg quit (its pipe broke): said below, in one line
                broken = True
            finally:
                w.close()
            _check_video(tmp, path, broken)
    atomic_write(path, writer=writer)


def _even(frame):
    """The frame with even sides (yuv420p): an odd side's last row or column repeated once."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2)) + ((0, 0),) * (frame.ndim - 2), mode="edge")


def _check_video(tmp, path, broken=False):
    """ffmpeg's exit status is not checked by imageio: a video it could not finish (a full disk) would
    be renamed over the output as if whole. Its container must read back (the index, written last)."""
    import shutil
    import subprocess
    from imageio_ffmpeg import get_ffmpeg_exe
    from ..errors import SkelanimError
    r = subprocess.run([get_ffmpeg_exe(), "-v", "error", "-i", str(tmp), "-map", "0:v:0", "-c", "copy", "-f", "null", "-"],
                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if r.returncode != 0 or broken:
        try:
            full = shutil.disk_usage(Path(tmp).parent).free < (1 << 20)
        except OSError:
            full = False
        raise SkelanimError("cannot write: " + ("No space left on device" if full else
                            "the video encoder (ffmpeg) could not finish the file (a file size limit, or the disk filling up?)"), path)
