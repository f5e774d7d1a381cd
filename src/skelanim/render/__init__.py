"""Offscreen rendering (moderngl on EGL), video writing and the interactive viewer."""
