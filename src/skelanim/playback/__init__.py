"""Per-instance playback state: time controllers, the layer stack, the animator and the crowd."""
from .time_controller import LoopMode, TimeController, Playlist, advance_phase, phase_to_time
from .layers import LayerStack
from .animator import Animator, CrossFade, LayerController
from .frame import Frame
from .crowd import Crowd
from .blend_space import BlendSpace

__all__ = ["LoopMode", "TimeController", "Playlist", "advance_phase", "phase_to_time", "LayerStack",
           "Animator", "Frame", "CrossFade", "LayerController", "Crowd", "BlendSpace"]
