"""Stick figures of the rider: one posture, a strip over the period, an animation.

World frame: x forward, y DOWN. Every drawing plots (x, -y) so that up is up, and the
rider faces +x (to the right). Link 1 (saddle + pelvis) is drawn as the saddle rectangle
(seed §4.3.1) with the pelvis as a line from M4 up through the hip A to L5.
"""
from __future__ import annotations

from typing import Optional, Sequence

import jax
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jrider.physics import data
from jrider.physics.model import JOINT_NAMES, LINK_PARENT, RiderModel, default_model
from jrider.physics.types import BaseState

# Segments as (name, from point, to point); points are "M4", a joint name, or "<link>_end"
# for the free ends of the foot, hand and head.
SEGMENTS = (
    ("pelvis", "M4", "L5"), ("thigh", "A", "B"), ("shank", "B", "C"), ("foot", "C", "foot_end"),
    ("abdomen", "L5", "T12"), ("trunk", "T12", "T1"), ("upper_arm", "D", "E"),
    ("forearm", "E", "F"), ("hand", "F", "hand_end"), ("neck", "T1", "CS1"),
    ("head", "CS1", "head_end"),
)
_FREE_ENDS = {"foot_end": 3, "hand_end": 8, "head_end": 10}     # link index (0-based)
_COLOURS = {"leg": "tab:blue", "spine": "tab:red", "arm": "tab:green", "head": "tab:purple"}
_SEG_COLOUR = {"pelvis": "spine", "thigh": "leg", "shank": "leg", "foot": "leg",
               "abdomen": "spine", "trunk": "spine", "upper_arm": "arm", "forearm": "arm",
               "hand": "arm", "neck": "head", "head": "head"}


def _new_figure(figsize) -> Figure:
    fig = Figure(figsize=figsize, constrained_layout=True)
    FigureCanvasAgg(fig)
    return fig


def level_base(n: Optional[int] = None) -> BaseState:
    """A still, level saddle with M4 at the origin; n frames (or unbatched if None)."""
    shape = () if n is None else (int(n),)
    z2, z = np.zeros(shape + (2,)), np.zeros(shape)
    return BaseState(z2, z2, z2, z, z, z)


def _joint_positions(model: RiderModel, base: BaseState, q):
    """Joint positions (..., 10, 2) and link angles (..., 11), world frame, in numpy: the
    same tree walk as :func:`jrider.forward_kinematics` (positions only), without a JAX
    compilation per batch shape."""
    place = np.asarray(model.joint_placement, dtype=np.float64)
    offset = np.asarray(model.joint_offset, dtype=np.float64)
    parent = np.asarray(LINK_PARENT)
    batch = q.shape[:-1]
    phi = [np.broadcast_to(np.asarray(base.angle, dtype=np.float64), batch)]
    origin = [np.broadcast_to(np.asarray(base.position, dtype=np.float64), batch + (2,))]
    for j in range(10):
        p = int(parent[j + 1])
        c, s = np.cos(phi[p]), np.sin(phi[p])
        rx, ry = place[j]
        origin.append(origin[p] + np.stack([c * rx - s * ry, s * rx + c * ry], axis=-1))
        phi.append(phi[p] + q[..., j] + offset[j])
    return np.stack(origin[1:], axis=-2), np.stack(phi, axis=-1)


def body_points(model: RiderModel, base: BaseState, q) -> dict:
    """World positions [m] (y down) of M4, the 10 joints and the three free ends.

    base: BaseState with fields (..., 2) / (...,); q: (..., 10) joint angles [rad].
    Returns {name: (..., 2) numpy array}, plus "saddle": (..., 5, 2) closed rectangle and
    "phi": (..., 11) link angles [rad].
    """
    q = np.asarray(q, dtype=np.float64)
    jp, phi = _joint_positions(model, base, q)
    m4 = np.asarray(base.position, dtype=np.float64) * np.ones(q.shape[:-1] + (2,))
    pts = {"M4": m4}
    for j, name in enumerate(JOINT_NAMES):
        pts[name] = jp[..., j, :]
    origin_of_link = {3: pts["C"], 8: pts["F"], 10: pts["CS1"]}
    for end, link in _FREE_ENDS.items():
        length = 0.01 * data.SEGMENT_LENGTH_CM[data.LINK_NAMES[link]]
        u1 = np.stack([np.cos(phi[..., link]), np.sin(phi[..., link])], axis=-1)
        pts[end] = origin_of_link[link] + length * u1
    # Saddle: a rectangle below the seat, M4 at the middle of its top face (link-1 frame:
    # u1 forward, u2 down).
    half, height = 0.005 * data.SADDLE_LENGTH_CM, 0.01 * data.SADDLE_HEIGHT_CM
    corners = np.array([[-half, 0.0], [half, 0.0], [half, height], [-half, height], [-half, 0.0]])
    c, s = np.cos(phi[..., 0])[..., None], np.sin(phi[..., 0])[..., None]
    rx = c * corners[:, 0] - s * corners[:, 1]
    ry = s * corners[:, 0] + c * corners[:, 1]
    pts["saddle"] = np.stack([rx, ry], axis=-1) + m4[..., None, :]
    pts["phi"] = phi
    return pts


def _frame_points(pts: dict, k) -> dict:
    return {n: v[k] for n, v in pts.items()}


class RiderArtists:
    """The artists of one stick figure, created once and moved with :meth:`set` (so an
    animation updates data instead of redrawing the axes)."""

    def __init__(self, ax, *, alpha: float = 1.0, lw: float = 2.5):
        from matplotlib.patches import Circle, Polygon
        # Behind the legs: in the sagittal view the leg hangs beside the saddle.
        self.saddle = ax.add_patch(Polygon(np.zeros((5, 2)), closed=True, facecolor="saddlebrown",
                                           edgecolor="black", alpha=0.5 * alpha, lw=1, zorder=0))
        self.segments = [ax.plot([], [], color=_COLOURS[_SEG_COLOUR[name]], lw=lw, alpha=alpha,
                                 solid_capstyle="round")[0] for name, _, _ in SEGMENTS]
        self.joints = ax.plot([], [], "o", color="black", ms=3.5, alpha=alpha)[0]
        self.head = ax.add_patch(Circle((0.0, 0.0), 0.05, facecolor="none",
                                        edgecolor=_COLOURS["head"], lw=2, alpha=alpha))
        self.highlight = ax.plot([], [], "o", color="red", ms=9, alpha=0.8)[0]

    @property
    def artists(self):
        return [self.saddle, *self.segments, self.joints, self.head, self.highlight]

    def set(self, pts: dict, *, dx: float = 0.0, dy: float = 0.0, highlight: Sequence[str] = ()):
        """Move to the posture pts (unbatched :func:`body_points`), shifted by dx, dy [m]
        in the world frame (y down)."""
        up = lambda p: np.stack([p[..., 0] + dx, -(p[..., 1] + dy)], axis=-1)  # plot -y: up
        self.saddle.set_xy(up(pts["saddle"]))
        for line, (_, a, b) in zip(self.segments, SEGMENTS):
            xy = up(np.stack([pts[a], pts[b]]))
            line.set_data(xy[:, 0], xy[:, 1])
        j = up(np.stack([pts[n] for n in JOINT_NAMES]))
        self.joints.set_data(j[:, 0], j[:, 1])
        # The head as a circle around the head segment's middle.
        h, c = up(pts["head_end"]), up(pts["CS1"])
        self.head.set_center(tuple((h + c) / 2))
        self.head.set_radius(0.5 * float(np.hypot(*(h - c))))
        hl = up(np.stack([pts[n] for n in highlight])) if len(highlight) else np.zeros((0, 2))
        self.highlight.set_data(hl[:, 0], hl[:, 1])
        return self.artists


def draw_rider(ax, pts: dict, *, dx: float = 0.0, dy: float = 0.0, alpha: float = 1.0,
               lw: float = 2.5, labels: bool = False, highlight: Sequence[str] = ()):
    """Draw one stick figure from :func:`body_points` (unbatched) on ``ax``.

    dx, dy: shift [m] in the world frame before plotting (y down); labels: annotate the
    joints with their names; highlight: joint names drawn as red dots (e.g. torque over its
    limit). Returns the :class:`RiderArtists`."""
    r = RiderArtists(ax, alpha=alpha, lw=lw)
    r.set(pts, dx=dx, dy=dy, highlight=highlight)
    if labels:
        for n in ("M4",) + JOINT_NAMES:
            x, y = pts[n][0] + dx, -(pts[n][1] + dy)
            ax.annotate(n, (x, y), xytext=(6, 2), textcoords="offset points", fontsize=8)
    ax.relim()            # set_data does not update the data limits by itself
    ax.autoscale_view()
    return r


def plot_posture(q=None, *, model: Optional[RiderModel] = None, base_angle: float = 0.0,
                 labels: bool = True, title: Optional[str] = None, figsize=(5.5, 7.0)) -> Figure:
    """One stick figure of posture q (10,) rad (default: seed Table A.21) on a still saddle
    tilted by base_angle [rad], joints named, with the joint angles listed in degrees."""
    model = default_model() if model is None else model
    q = np.deg2rad(np.asarray(data.POSTURE_DEG)) if q is None else np.asarray(q, dtype=np.float64)
    if q.shape != (10,):
        raise ValueError(f"q must have shape (10,), got {q.shape}")
    base = level_base()._replace(angle=np.float64(base_angle))
    pts = body_points(model, base, q)
    fig = _new_figure(figsize)
    ax = fig.add_subplot()
    draw_rider(ax, pts, labels=labels)
    ax.annotate("forward (+x)", xy=(0.45, 0.95), xytext=(0.15, 0.95),
                arrowprops=dict(arrowstyle="->"), fontsize=8, va="center")
    text = "\n".join(f"{'θ_' + n:<6} = {np.rad2deg(v):7.1f}°" for n, v in zip(JOINT_NAMES, q))
    ax.text(0.02, 0.02, text, transform=ax.transAxes, ha="left", va="bottom", fontsize=7,
            family="monospace", bbox=dict(facecolor="white", alpha=0.8, edgecolor="0.8"))
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x forward [m]")
    ax.set_ylabel("up = −y [m]")
    ax.set_title(title or "Rider posture (seed Table A.21)")
    return fig


def _over_limit(ev, problem, margin_Nm: float = 0.05):
    """(T, 10) bool: torque beyond its limit by more than margin (a limit held exactly at
    a grid point is not 'over')."""
    return np.abs(np.asarray(ev.torques)) > np.asarray(problem.params.torque_limits) + margin_Nm


def _problem_frames(problem, a, fps=30.0):
    """Evaluation and body points at the frames t0 + k / fps (fps 30: shared, cached)."""
    from jrider.plotting.trajectory import FPS, frame_evaluation
    if fps == FPS:
        ev = frame_evaluation(problem, a)
    else:
        n = int(np.floor((problem.tf - problem.t0) * fps + 1e-9))
        ev = jax.device_get(problem.evaluate(a, problem.t0 + np.arange(n + 1) / fps))
    return ev, body_points(problem.params.model, ev.base, ev.theta)


def plot_posture_strip(problem, a, *, n: int = 7, spacing: float = 1.1,
                       title: Optional[str] = None, figsize=None) -> Figure:
    """The posture at n (about) equally spaced video frames over [t0, tf] (seed Figs
    7.47/7.48), side by side. Each figure is drawn relative to M4's forward position (the
    horse's travel is removed) and spaced ``spacing`` m apart; vertical motion is kept.
    Joints whose torque exceeds its limit at that time are marked red."""
    ev_all, pts_all = _problem_frames(problem, a)
    idx = np.unique(np.round(np.linspace(0, ev_all.t.size - 1, int(n))).astype(int))
    ev = ev_all._replace(torques=np.asarray(ev_all.torques)[idx], t=np.asarray(ev_all.t)[idx],
                         base=type(ev_all.base)(*(np.asarray(f)[idx] for f in ev_all.base)))
    pts = {k: v[idx] for k, v in pts_all.items()}
    t = np.asarray(ev.t)
    over = _over_limit(ev, problem)
    fig = _new_figure(figsize or (1.6 * len(t) + 1.0, 4.6))
    ax = fig.add_subplot()
    y0 = float(np.asarray(ev.base.position)[0, 1])
    # Time labels under the feet (a raised arm may reach above the head).
    bottom = -(max(float(v[..., 1].max()) for k, v in pts.items() if k != "phi") - y0) - 0.1
    for k, tk in enumerate(t):
        shift_x = -float(pts["M4"][k, 0]) + k * spacing
        draw_rider(ax, _frame_points(pts, k), dx=shift_x, dy=-y0,
                   highlight=[JOINT_NAMES[j] for j in np.flatnonzero(over[k])])
        ax.text(k * spacing, bottom, f"t = {tk:.2f} s", ha="center", va="top", fontsize=9)
    ax.set_aspect("equal")
    ax.set_yticks([])
    ax.set_xticks([])
    for side in ("top", "right", "left", "bottom"):
        ax.spines[side].set_visible(False)
    fig.suptitle(title or f"Posture over the period ({problem.name.replace('_', ' ')}); "
                 "red: joint torque over its limit", fontsize=10)
    return fig


def animate(problem, a, path, *, fps: float = 30.0, dpi: int = 80, follow: bool = True,
            progress=None):
    """Write an animation of the rider on the moving saddle to ``path`` (.gif with Pillow,
    .mp4 with ffmpeg), one frame per 1/fps s over [t0, tf].

    follow: keep the camera on the saddle (the horse's forward travel removed, the bounce
    kept); otherwise the world is fixed and the rider moves through it. Joints whose torque
    exceeds its limit are marked red. progress: optional callable(frame, n_frames).
    Returns the path."""
    from matplotlib import animation as _anim

    path = str(path)
    ev, pts = _problem_frames(problem, a, fps)
    t = np.asarray(ev.t)
    n = t.size
    over = _over_limit(ev, problem)
    x_shift = -pts["M4"][:, 0] if follow else np.zeros(n)
    y0 = float(pts["M4"][0, 1])
    # Bounds over every point of every frame (a raised arm included).
    xy = np.concatenate([pts[k].reshape(n, -1, 2) for k in pts if k != "phi"], axis=1)
    allx = (xy[..., 0] + x_shift[:, None]).ravel()
    ally = xy[..., 1].ravel() - y0
    pad = 0.12
    fig = _new_figure((5.0, 6.0))
    ax = fig.add_subplot()
    xlim = (allx.min() - pad, allx.max() + pad)
    ylim = (-ally.max() - pad, -ally.min() + pad)

    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.axhline(0.0, color="0.6", lw=0.8, ls="--")   # M4 height at t0
    ax.set_xlabel("x forward, relative to the saddle [m]" if follow else "x forward [m]")
    ax.set_ylabel("up [m]")
    rider = RiderArtists(ax)
    title = ax.set_title("", fontsize=10)

    def pose(k):
        rider.set(_frame_points(pts, k), dx=float(x_shift[k]), dy=-y0,
                  highlight=[JOINT_NAMES[j] for j in np.flatnonzero(over[k])])
        title.set_text(f"{problem.name.replace('_', ' ')}   t = {t[k]:.3f} s"
                       + ("   (red: torque over its limit)" if over[k].any() else ""))

    def draw(k):
        pose(k)
        if progress is not None:
            progress(k, n)
        return rider.artists + [title]

    # lay the figure out once, on the longest title, and keep that layout for every
    # frame: re-solving the constrained layout for every frame would dominate the writing time
    pose(int(np.argmax(over.any(axis=1))) if over.any() else 0)
    fig.canvas.draw()
    fig.set_layout_engine("none")
    if path.lower().endswith(".mp4"):
        anim = _anim.FuncAnimation(fig, draw, frames=n, blit=False)
        anim.save(path, writer=_anim.FFMpegWriter(fps=fps), dpi=dpi)
    else:
        _save_gif(fig, rider.artists + [title], draw, n, path, fps=fps, dpi=dpi)
    return path


def _save_gif(fig, moving, draw, n: int, path: str, *, fps: float, dpi: int) -> None:
    """Write n frames (``draw(k)`` poses frame k) as a GIF, drawing the static part of the
    figure (axes, ticks, grid: most of a frame's rendering) once and, for each frame, only
    the ``moving`` artists over it (blitting). The frames are the RGBA images matplotlib's
    PillowWriter saves, with its timing and looping; the moving artists are drawn above
    the static ones (the saddle patch above the grid lines)."""
    from PIL import Image

    fig.set_dpi(dpi)
    canvas = fig.canvas
    for a in moving:
        a.set_animated(True)
    canvas.draw()                                   # the static part only
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for k in range(n):
        canvas.restore_region(background)
        draw(k)
        for a in moving:
            fig.draw_artist(a)
        frames.append(Image.fromarray(np.asarray(canvas.buffer_rgba()).copy()))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=gif_durations(n, fps), loop=0)


def gif_durations(n: int, fps: float) -> list:
    """(n,) frame durations [ms] that play n frames at fps in real time: a GIF stores each
    delay in whole centiseconds, so at 30 fps the frames alternate 30 and 40 ms (3, 3, 4
    cs), the time at the end of frame k within 5 ms of (k + 1) / fps."""
    ends = np.round(100.0 * np.arange(n + 1) / fps)          # centiseconds
    return [int(10 * d) for d in np.diff(ends)]
