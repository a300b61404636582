"""Saddle motion: the prescribed motion of link 1 (saddle + pelvis) at marker M4.

A :class:`SaddleMotion` is a JAX pytree: its ``kind`` (and the window ``t0``/``tf`` where
fixed) are static, its parameters are traced arrays, so ``jit``/``vmap``/``grad`` over the
parameters need no recompilation. ``motion.state(t)`` returns a :class:`jrider.BaseState`
at any times ``t`` of shape (...,); velocity and acceleration are the analytic derivatives
of the position (and likewise for the angle), never finite differences.

Three kinds (world frame: x forward, y down, angles from +x toward +y; SI units):

``"fourier"``  periodic gait, per channel c in (x, y, theta), s = t - tref::

    c(t) = offset_c + trend_c s + sum_k [cos_ck cos(k w s) + sin_ck sin(k w s)],  w = 2 pi / period

``"stop"``     the same gait whose speed drops smoothly to zero (minimum-jerk profile, see
               :func:`sudden_stop`), the oscillation fading with the speed.
``"spline"``   piecewise polynomials (scipy ``PPoly`` layout) fitted to measured markers.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jrider.physics.types import BaseState
from jrider.saddle import data

_KINDS = ("fourier", "stop", "spline")


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["params"], meta_fields=["kind", "t0", "fixed_tf"])
@dataclasses.dataclass(frozen=True, eq=False)  # params hold arrays: identity equality
class SaddleMotion:
    """Motion of link 1 at M4 (see module docstring).

    kind:     static, one of "fourier", "stop", "spline".
    params:   dict of traced float64 arrays (layout per kind, see the constructors).
    t0:       static start of the default time window (s).
    fixed_tf: static end of the default window (s), or None: t0 + period (periodic kinds).
    """

    kind: str
    params: dict
    t0: float = 0.0
    fixed_tf: Optional[float] = None

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"unknown SaddleMotion kind {self.kind!r}; expected one of {_KINDS}")

    @property
    def period(self):
        """Period in s (traced scalar) for the periodic kind, else None."""
        return self.params["period"] if self.kind == "fourier" else None

    @property
    def tf(self):
        """End of the default time window (s): t0 + period when periodic."""
        if self.fixed_tf is not None:
            return self.fixed_tf
        return self.t0 + self.params["period"]

    def state(self, t) -> BaseState:
        """BaseState of link 1 at M4 at times ``t`` (..., ) in s; fields (..., 2) / (...,)."""
        t = jnp.asarray(t, dtype=jnp.float64)
        if self.kind == "fourier":
            p, v, a = _fourier_channels(self.params, t)
        elif self.kind == "stop":
            p, v, a = _stop_channels(self.params, t)
        else:
            p, v, a = _spline_channels(self.params, t)
        return BaseState(position=p[..., :2], velocity=v[..., :2], acceleration=a[..., :2],
                         angle=p[..., 2], rate=v[..., 2], angular_acceleration=a[..., 2])

    __call__ = state


# ---------------------------------------------------------------------------------------
# Evaluation (pure jnp). Each returns value, first and second derivative, shape (..., 3)
# for the channels (x, y, theta).

def _harmonics(params, s):
    """Zero-mean Fourier part and its two derivatives at s (...,) -> 3 x (..., 3)."""
    cos_c, sin_c = params["cos"], params["sin"]               # (3, H)
    k = jnp.arange(1, cos_c.shape[-1] + 1, dtype=jnp.float64)
    kw = k * (2.0 * jnp.pi / params["period"])                 # (H,) rad/s
    ph = s[..., None] * kw                                     # (..., H)
    c, sn = jnp.cos(ph), jnp.sin(ph)
    val = c @ cos_c.T + sn @ sin_c.T
    der = (-sn * kw) @ cos_c.T + (c * kw) @ sin_c.T
    acc = -((c * kw**2) @ cos_c.T + (sn * kw**2) @ sin_c.T)
    return val, der, acc


@jax.jit  # eager calls would otherwise dispatch op by op; inside a jit it inlines
def _fourier_channels(params, t):
    s = t - params["tref"]
    h, hd, hdd = _harmonics(params, s)
    pos = params["offset"] + params["trend"] * s[..., None] + h
    vel = params["trend"] + hd
    return pos, vel, hdd


def _min_jerk(u):
    """Minimum-jerk step S(u) = 10u^3 - 15u^4 + 6u^5, its derivatives and integral, u in [0, 1]."""
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    d1 = 30.0 * u**2 * (1.0 - u) ** 2
    d2 = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    integral = u**4 * (2.5 - 3.0 * u + u**2)
    return s, d1, d2, integral


@jax.jit  # eager calls would otherwise dispatch op by op; inside a jit it inlines
def _stop_channels(params, t):
    """Gait with speed factor e(t) = 1 - S(u), u = clip((t - t_start)/D, 0, 1).

    position = offset + trend * P(t) + e_f(t) * harmonics(t), P' = 1 - S(u) (progress),
    e_f = 1 - fade * S(u) (the oscillation fades with the speed when fade = 1).
    """
    dur = params["duration"]
    t_start = params["stop_time"] - 0.5 * dur
    t_end = t_start + dur
    u = jnp.clip((t - t_start) / dur, 0.0, 1.0)
    S, S1, S2, Si = _min_jerk(u)
    s = t - params["tref"]
    # P(t) = int_tref^t (1 - S): linear before the stop, constant after it (C-infinity
    # outside the window, C2 velocity at its ends because S', S'' vanish there).
    prog = jnp.minimum(t, t_end) - params["tref"] - dur * Si
    prog_d = 1.0 - S
    prog_dd = -S1 / dur
    fade = params["fade"]
    e, e_d, e_dd = 1.0 - fade * S, -fade * S1 / dur, -fade * S2 / dur**2
    h, hd, hdd = _harmonics(params, s)
    tr = params["trend"]
    ex = lambda a: a[..., None]  # noqa: E731  (broadcast a (...,) factor over channels)
    pos = params["offset"] + tr * ex(prog) + ex(e) * h
    vel = tr * ex(prog_d) + ex(e_d) * h + ex(e) * hd
    acc = tr * ex(prog_dd) + ex(e_dd) * h + 2.0 * ex(e_d) * hd + ex(e) * hdd
    return pos, vel, acc


@jax.jit  # eager calls would otherwise dispatch op by op; inside a jit it inlines
def _spline_channels(params, t):
    """Piecewise polynomials: breaks (n+1,), coefs (k+1, n, 3), highest power first.

    Outside [breaks[0], breaks[-1]] the end pieces are extrapolated (as scipy PPoly does).
    """
    breaks, coefs = params["breaks"], params["coefs"]
    n = coefs.shape[1]
    deg = coefs.shape[0] - 1
    idx = jnp.clip(jnp.searchsorted(breaks, t, side="right") - 1, 0, n - 1)
    dt = (t - breaks[idx])[..., None]                          # (..., 1)
    c = coefs[:, idx, :]                                       # (k+1, ..., 3)
    # Horner's scheme with the first and second derivatives carried alongside.
    val = c[0]
    der = jnp.zeros_like(val)
    acc = jnp.zeros_like(val)
    for j in range(1, deg + 1):
        acc = acc * dt + 2.0 * der
        der = der * dt + val
        val = val * dt + c[j]
    return val, der, acc


# ---------------------------------------------------------------------------------------
# Constructors.

def _f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


def fourier_motion(period, offset, trend, cos, sin, tref=0.0, t0=0.0) -> SaddleMotion:
    """Periodic motion from Fourier coefficients (see module docstring).

    period (s); offset (3,) [m, m, rad]; trend (3,) [m/s, m/s, rad/s]; cos, sin (3, H)
    coefficients of harmonics 1..H of x, y (m) and theta (rad); tref (s) phase origin.
    """
    cos, sin = _f64(cos), _f64(sin)
    if cos.shape != sin.shape or cos.ndim < 2 or cos.shape[-2] != 3:
        raise ValueError(f"cos and sin must both be (3, H); got {cos.shape} and {sin.shape}")
    params = dict(period=_f64(period), offset=_f64(offset) * jnp.ones(3), trend=_f64(trend) * jnp.ones(3),
                  cos=cos, sin=sin, tref=_f64(tref))
    return SaddleMotion("fourier", params, t0=float(t0))


def spline_motion(breaks, coefs) -> SaddleMotion:
    """Piecewise-polynomial motion: breaks (n+1,) s, coefs (k+1, n, 3) (x, y m; theta rad).

    Coefficients in scipy ``PPoly`` layout (highest power first, local variable t - breaks[i]).
    """
    breaks_np = np.asarray(breaks, dtype=np.float64)
    coefs = _f64(coefs)
    if breaks_np.ndim != 1 or coefs.ndim != 3 or coefs.shape[1] != breaks_np.size - 1 or coefs.shape[2] != 3:
        raise ValueError(f"need breaks (n+1,) and coefs (k+1, n, 3); got {breaks_np.shape} and {coefs.shape}")
    return SaddleMotion("spline", dict(breaks=_f64(breaks_np), coefs=coefs),
                        t0=float(breaks_np[0]), fixed_tf=float(breaks_np[-1]))


def _component_coeffs(components, n_harmonics):
    """(channel, k, amplitude, phase) list -> cos, sin (3, H) for A cos(k w s + phase)."""
    cos = jnp.zeros((3, n_harmonics))
    sin = jnp.zeros((3, n_harmonics))
    for ch, k, amp, phase in components:
        amp, phase = _f64(amp), _f64(phase)
        cos = cos.at[ch, k - 1].add(amp * jnp.cos(phase))
        sin = sin.at[ch, k - 1].add(-amp * jnp.sin(phase))
    return cos, sin


def _merge(defaults, overrides, name):
    unknown = set(overrides) - set(defaults)
    if unknown:
        raise TypeError(f"{name}() got unknown parameter(s) {sorted(unknown)}; "
                        f"valid: {sorted(defaults)}")
    return {**defaults, **overrides}


def _gait(p, vertical_k, beat_k, t0=0.0) -> SaddleMotion:
    """Common form of trot/walk/canter (x, y, theta channels 0, 1, 2).

    x = x0 + speed s - (surge_range/2) sin(k w s + surge_phase)
    y = y0 + (vertical_range/2) cos(k w s + vertical_phase)
          + (vertical_range/2) beat_ratio cos(beat_k w s + beat_phase)
          + (vertical_range/2) asymmetry cos(w s + asymmetry_phase)
    theta = pitch_mean + (pitch_range/2) cos(k w s + pitch_phase)
    with k = vertical_k (the dominant harmonic). y is down: +cos at s = 0 is the lowest
    saddle point; the surge term makes the forward speed lowest there too.
    """
    half = 0.5 * _f64(p["vertical_range"])
    comps = [
        (0, vertical_k, -0.5 * _f64(p["surge_range"]), _f64(p["surge_phase"]) - jnp.pi / 2),
        (1, vertical_k, half, p["vertical_phase"]),
        (1, 1, half * _f64(p["asymmetry"]), p["asymmetry_phase"]),
        (2, vertical_k, 0.5 * _f64(p["pitch_range"]), p["pitch_phase"]),
    ]
    if beat_k is not None:
        comps.append((1, beat_k, half * _f64(p["beat_ratio"]), p["beat_phase"]))
    n_h = max(vertical_k, beat_k or 1)
    cos, sin = _component_coeffs(comps, n_h)
    offset = jnp.stack([_f64(p["x0"]), _f64(p["y0"]), _f64(p["pitch_mean"])])
    trend = jnp.stack([_f64(p["speed"]), _f64(0.0), _f64(0.0)])
    return fourier_motion(p["period"], offset, trend, cos, sin, tref=0.0, t0=t0)


def trot(**overrides) -> SaddleMotion:
    """Sitting trot: periodic, two beats per stride (dominant harmonic 2).

    Parameters (defaults and sources in :data:`jrider.saddle.data.TROT`): speed (m/s),
    period (s), vertical_range (m, peak to peak), surge_range (m, peak to peak),
    pitch_range (rad, peak to peak), pitch_mean (rad), x0, y0 (m), phases (rad),
    asymmetry (ratio of a first-harmonic vertical term: unequal diagonals). Values may be
    jax arrays (traced): ``jax.vmap(lambda r: trot(vertical_range=r).state(t))(rs)``.
    """
    p = _merge(data.TROT, overrides, "trot")
    return _gait(p, vertical_k=2, beat_k=None)


def walk(**overrides) -> SaddleMotion:
    """Walk: four-beat gait; vertical dominant harmonic 2, a harmonic-4 term for the beats.

    Parameters as :func:`trot` plus beat_ratio, beat_phase; defaults in
    :data:`jrider.saddle.data.WALK`.
    """
    p = _merge(data.WALK, overrides, "walk")
    return _gait(p, vertical_k=2, beat_k=4)


def canter(**overrides) -> SaddleMotion:
    """Canter: three-beat gait; dominant harmonic 1 (one suspension per stride), a
    harmonic-3 term for the beats. Defaults in :data:`jrider.saddle.data.CANTER`."""
    p = _merge(data.CANTER, overrides, "canter")
    return _gait(p, vertical_k=1, beat_k=3)


def sudden_stop(**overrides) -> SaddleMotion:
    """Sitting trot that decelerates smoothly to rest, centred at ``stop_time``.

    Speed v(t) = speed * (1 - S(u)), u = (t - stop_time + duration/2) / duration clipped to
    [0, 1], S the minimum-jerk step 10u^3 - 15u^4 + 6u^5 (Flash & Hogan 1985): the speed
    is C2 (position C3), exactly the trot before the window and exactly at rest after it.
    Peak deceleration of the mean motion = 1.875 * speed / duration (at stop_time); the
    stopping distance is speed * duration / 2. The gait oscillation is multiplied by
    1 - fade * S(u) (fade = 1: it dies out with the speed).

    Parameters: those of :func:`trot` plus stop_time (s), duration (s), fade (0..1),
    peak_deceleration (m/s^2; if given, sets duration = 1.875 speed / peak_deceleration),
    t0, tf (default window, s). Defaults in :data:`jrider.saddle.data.SUDDEN_STOP`.
    """
    defaults = {**data.TROT, **data.SUDDEN_STOP}
    p = _merge(defaults, overrides, "sudden_stop")
    if p["peak_deceleration"] is not None:
        if "duration" in overrides:
            raise TypeError("sudden_stop(): give either duration or peak_deceleration, not both")
        p["duration"] = 1.875 * _f64(p["speed"]) / _f64(p["peak_deceleration"])
    base = _gait(p, vertical_k=2, beat_k=None)
    params = dict(base.params, stop_time=_f64(p["stop_time"]), duration=_f64(p["duration"]),
                  fade=_f64(p["fade"]))
    # params["period"] stays: it is the base period of the (fading) gait oscillation.
    return SaddleMotion("stop", params, t0=float(p["t0"]), fixed_tf=float(p["tf"]))


def peak_deceleration(motion: SaddleMotion) -> Any:
    """Peak deceleration of the mean (non-oscillating) motion of a "stop" motion, m/s^2."""
    if motion.kind != "stop":
        raise ValueError(f"peak_deceleration needs a 'stop' motion, got {motion.kind!r}")
    return 1.875 * motion.params["trend"][0] / motion.params["duration"]
