"""Per-instance playback state: time controllers, cross-fades, the animator and the crowd."""
from .time_controller import LoopMode, TimeController, Playlist, advance_phase, phase_to_time
from .animator import Animator, Frame, CrossFade
from .crowd import Crowd

__all__ = ["LoopMode", "TimeController", "Playlist", "advance_phase", "phase_to_time",
           "Animator", "Frame", "CrossFade", "Crowd"]
