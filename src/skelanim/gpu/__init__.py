"""GPU backend: the design's compute shaders over storage buffers, through moderngl.

Imports without a GPU; the context is created on first use (EGL, headless), and a missing
OpenGL 4.3 context raises BackendError with what to install.
"""
from .pipeline import GpuPipeline, GpuAnimator

__all__ = ["GpuPipeline", "GpuAnimator"]
