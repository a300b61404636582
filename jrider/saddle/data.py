"""Default parameters of the parametric saddle motions, each with its provenance.

Units: SI and radians (m, s, m/s, rad). World frame: x forward, y down; angles positive
from +x toward +y (saddle front down = positive pitch). The seed's own saddle data
(Appendix A.7) survive as figure captions only, so every default below is either from the
seed's text, from a published source cited here (and in docs/design.md), or marked as a
jrider choice.
Where a number is a jrider choice, no published value was verified for it: override it
with measured data (:func:`jrider.saddle.from_markers`) when you have them.

Phase convention (all gaits): t = 0 is the lowest point of the saddle (y largest), taken
as mid-stance of the first diagonal/beat.
"""
import math

_DEG = math.pi / 180.0

#: Sitting trot (two beats per stride: the dominant vertical harmonic is 2).
TROT = dict(
    # Seed Appendix A.6 inputs ("t_f: 1.2 (period of sitting trot)") and §7.1 (Fig. 7.47,
    # "one period of the horse motion 1.2 sec").
    period=1.2,
    # Ridden trot 2.6-3.6 m/s (Wiestner et al. 2014). The seed
    # §3.1.2 gives 8-10 km/h (2.2-2.8 m/s) as the usual trot speed. 3.0 m/s: middle of
    # Wiestner's range.
    speed=3.0,
    # Saddle vertical range 4.5-5 % of withers height (Licka et al. 2001): 6.8-8.3 cm for
    # withers heights 1.5-1.65 m; 7.5 cm lies inside that range.
    vertical_range=0.075,
    # jrider choice (a small surge): 3 cm peak to peak of forward displacement
    # about the mean progression, i.e. +-0.16 m/s speed and +-1.6 m/s^2 at harmonic 2.
    surge_range=0.03,
    # jrider choice (a small pitch): 3 deg peak to peak.
    pitch_range=3.0 * _DEG,
    # Mean saddle line horizontal (the posture angles of Table A.21 are relative to link 1).
    pitch_mean=0.0,
    # World origin at M4's mean position at t = 0.
    x0=0.0,
    y0=0.0,
    # Phases (rad) of the harmonic terms, see jrider.saddle.motion._gait. vertical 0: lowest
    # point at t = 0. surge 0: forward speed lowest at the lowest point (the stance limbs
    # brake in the first half of stance and propel in the second; physical reasoning, not a
    # measured phase). pitch 0: jrider choice (front of the saddle lowest at t = 0).
    vertical_phase=0.0,
    surge_phase=0.0,
    pitch_phase=0.0,
    # Left/right diagonal asymmetry: amplitude of a first-harmonic vertical term relative
    # to vertical_range/2. 0 = symmetric trot (jrider choice).
    asymmetry=0.0,
    asymmetry_phase=0.0,
)

#: Walk (four beats; the trunk rises and falls twice per stride, so the dominant vertical
#: harmonic is 2 and a harmonic-4 term of relative size beat_ratio marks the four beats).
WALK = dict(
    TROT,
    # jrider choice: stride period 1.1 s (no source verified).
    period=1.1,
    # Seed §3.1.1: walk "average speed is 5-7 km/h" (1.4-1.9 m/s); 1.6 m/s ~ 5.8 km/h.
    speed=1.6,
    # jrider choices (no source verified): smaller oscillations than the trot.
    vertical_range=0.04,
    surge_range=0.03,
    pitch_range=2.0 * _DEG,
    beat_ratio=0.15,
    beat_phase=0.0,
)

#: Canter (three beats, one suspension per stride: dominant vertical harmonic 1, and a
#: harmonic-3 term of relative size beat_ratio for the beats).
CANTER = dict(
    TROT,
    # jrider choice: stride period 0.65 s (no source verified).
    period=0.65,
    # Seed §3.1.3: canter "average speed ... is 16-27 km/h" (4.4-7.5 m/s); 5 m/s = 18 km/h.
    speed=5.0,
    # jrider choices (no source verified): larger vertical motion and the canter's
    # rocking pitch.
    vertical_range=0.10,
    surge_range=0.05,
    pitch_range=8.0 * _DEG,
    beat_ratio=0.15,
    beat_phase=0.0,
)

#: Sudden stop from the sitting trot (TROT parameters plus these).
SUDDEN_STOP = dict(
    # Seed §7.2: "The sudden stop occurs at t = 0.6 sec".
    stop_time=0.6,
    # jrider choice (the seed's stop functions, Appendix A.5 Figs. A.10-A.12, are lost):
    # a 0.6 s minimum-jerk deceleration from 3 m/s, i.e. peak deceleration
    # 1.875 * 3.0 / 0.6 = 9.4 m/s^2 (~0.96 g) at t = 0.6 s and 0.9 m stopping distance,
    # with the window [0.3, 0.9] s inside the seed's [0, 1.2] s.
    duration=0.6,
    # Alternative to duration (m/s^2); None: use duration.
    peak_deceleration=None,
    # The gait oscillation dies out with the speed (1) or continues (0) (jrider choice).
    fade=1.0,
    # Default time window: the seed's t0 = 0, tf = 1.2 s (Appendix A.6).
    t0=0.0,
    tf=1.2,
)

#: Marker-fit defaults (jrider choices).
FIT = dict(
    # Longest NaN gap (frames) that from_markers fills by interpolation.
    max_gap=10,
    # Fewest frames accepted.
    min_frames=8,
    # Largest number of harmonics tried by the periodic Fourier fit (chosen by BIC).
    max_harmonics=20,
    # Spline degree of the non-periodic smoothing fit (5: acceleration is C2).
    spline_degree=5,
    # |u1 x u2d| below this (sine of the M1M2-M1M3 angle) is refused as collinear.
    collinear_tol=1e-3,
    # Relative tolerance of the frame spacing.
    sampling_rtol=1e-3,
)
