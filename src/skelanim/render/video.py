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


def write(path, frames, fps):
    from ..files import atomic_write
    ext = check_output(path)
    frames = list(frames)
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise MissingDependencyError("writing images needs imageio: pip install 'skelanim[render]'") from None

    def writer(tmp):
        if ext == ".png":
            from PIL import Image
            Image.fromarray(frames[0]).save(tmp, format="PNG")
        elif ext == ".gif":
            # GIF delays are in 10 ms steps: round the running total, so the whole loop keeps its length
            edges = np.round(np.arange(len(frames) + 1) * (100.0 / fps)) * 10
            imageio.mimsave(tmp, frames, format="GIF", duration=np.diff(edges).tolist(), loop=0)
        else:
            w = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                   macro_block_size=8, pixelformat="yuv420p")
            try:
                for f in frames:
                    w.append_data(f)
            finally:
                w.close()
    atomic_write(path, writer=writer)
