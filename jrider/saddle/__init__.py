"""Saddle motion: the prescribed motion of link 1 (saddle + pelvis) at marker M4.

Parametric gaits (:func:`trot`, :func:`walk`, :func:`canter`, :func:`sudden_stop`),
motions fitted to measured saddle markers (:func:`from_markers`), and marker readers and
writers (:func:`read_csv`, :func:`write_csv`, :func:`read_c3d`, :func:`write_c3d`).
"""
from jrider.saddle.io import MarkerFileError, read_c3d, read_csv, write_c3d, write_csv
from jrider.saddle.markers import MarkerDataError, MarkerGapWarning, MissingMarkerError, from_markers, link1_frames
from jrider.saddle.motion import (
                                  SaddleMotion,
                                  canter,
                                  fourier_motion,
                                  peak_deceleration,
                                  spline_motion,
                                  sudden_stop,
                                  trot,
                                  walk,
)

__all__ = [
    "SaddleMotion", "trot", "walk", "canter", "sudden_stop", "fourier_motion",
    "spline_motion", "peak_deceleration",
    "from_markers", "link1_frames", "MarkerDataError", "MissingMarkerError", "MarkerGapWarning",
    "read_csv", "write_csv", "read_c3d", "write_c3d", "MarkerFileError",
]
