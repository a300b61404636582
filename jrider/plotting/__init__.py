"""Figures (matplotlib, Agg canvas; no pyplot state is touched).

Every function returns a :class:`matplotlib.figure.Figure` (save it with ``fig.savefig``)
except :func:`animate`, which writes a file. Trajectory figures take a Problem and a
design vector a (e.g. ``sol.params``).
"""
from jrider.plotting.posture import animate, body_points, draw_rider, plot_posture, plot_posture_strip
from jrider.plotting.saddle import plot_saddle_kinematics
from jrider.plotting.sensitivity import plot_sensitivities
from jrider.plotting.trajectory import plot_angles, plot_horse_wrench, plot_torques

__all__ = ["plot_saddle_kinematics", "plot_angles", "plot_torques", "plot_horse_wrench",
           "plot_posture", "plot_posture_strip", "animate", "body_points", "draw_rider",
           "plot_sensitivities"]
