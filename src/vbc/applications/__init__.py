"""Applications of coordinates: bind a mesh to a cage, deform it, interpolate values, animate.

Every function works for any :class:`vbc.coordinates.CoordinateFunction` (VBC models and the
classical methods), in 2D and 3D.
"""
from .animate import DeformedFrames, animate_mesh, inbetween, write_frames_dir, write_video
from ..geometry.io import read_deformed_cage
from .binding import Binding, bind, is_binding_file
from .interpolate import interpolate, random_colors, read_values, values_to_colors

__all__ = [
    "Binding", "bind", "is_binding_file", "read_deformed_cage", "interpolate", "read_values",
    "random_colors", "values_to_colors", "inbetween", "DeformedFrames", "animate_mesh",
    "write_video", "write_frames_dir",
]
