"""Link-1 motion from saddle markers: frame construction, noisy round trips, files, bad input."""
import math
import sys
import warnings

import numpy as np
import pytest

import jrider  # noqa: F401  (float64)
from jrider.saddle import (
    MarkerDataError,
    MarkerFileError,
    MarkerGapWarning,
    MissingMarkerError,
    from_markers,
    link1_frames,
    read_c3d,
    read_csv,
    sudden_stop,
    trot,
    write_c3d,
    write_csv,
)

# Marker positions in link-1 coordinates (u1 forward along the saddle, u2 "down" in the
# saddle plane), m: M1 rear, M2 front, M3 below the M1-M2 line, M4 the frame origin.
OFFSETS = {"M1": (-0.20, 0.0), "M2": (0.25, 0.0), "M3": (-0.10, 0.12), "M4": (0.0, 0.0)}
Z_SIDE = -0.20  # the markers sit on the saddle's side: constant z


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def synth(motion, t, noise=0.0, seed=0, dim=3):
    """Markers {name: (T, dim)} carried rigidly by link 1 of ``motion``, plus Gaussian noise (m)."""
    st = motion.state(t)
    p, th = np.asarray(st.position), np.asarray(st.angle)
    rng = np.random.default_rng(seed)
    out = {}
    for name, off in OFFSETS.items():
        xy = p + np.einsum("tij,j->ti", _rot(th), np.array(off))
        xyz = np.column_stack([xy, np.full(len(t), Z_SIDE)])[:, :dim]
        out[name] = xyz + noise * rng.standard_normal(xyz.shape)
    return out


def _err(a, b, sl=slice(None)):
    return np.abs(np.asarray(a) - np.asarray(b))[sl].max()


# ---------------------------------------------------------------------------------------
# Frame construction (seed §5.2.1 (i)).

def test_link1_frame_is_the_seed_construction():
    t = np.linspace(0.0, 1.2, 50)
    m = trot(pitch_range=0.4)
    mk = synth(m, t)
    C, theta = link1_frames(mk["M1"], mk["M2"], mk["M3"])
    np.testing.assert_allclose(theta, np.asarray(m.state(t).angle), atol=1e-12)
    # Orthonormal, right-handed, u1 along M1 -> M2, u3 along +z (M3 below the M1-M2 line).
    np.testing.assert_allclose(np.einsum("tji,tjk->tik", C, C), np.broadcast_to(np.eye(3), C.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, atol=1e-12)
    d = mk["M2"] - mk["M1"]
    np.testing.assert_allclose(C[:, :, 0], d / np.linalg.norm(d, axis=1)[:, None], atol=1e-12)
    np.testing.assert_allclose(C[:, :, 2], np.broadcast_to([0, 0, 1.0], (50, 3)), atol=1e-12)
    # For a planar frame the seed's axis-angle formula gives the same |theta|.
    beta = (np.trace(C, axis1=1, axis2=2) - 1.0) / 2.0
    np.testing.assert_allclose(np.arccos(np.clip(beta, -1, 1)), np.abs(theta), atol=1e-7)
    # 2-D markers (x, y only) give the same angle.
    mk2 = synth(m, t, dim=2)
    _, theta2 = link1_frames(mk2["M1"], mk2["M2"], mk2["M3"])
    np.testing.assert_allclose(theta2, theta, atol=1e-12)


def test_link1_angle_is_unwrapped_and_independent_of_m3_side():
    a = np.linspace(3.0, 3.4, 40)  # crosses +pi
    u = np.column_stack([np.cos(a), np.sin(a)])
    m1 = np.zeros((40, 2))
    m2 = 0.4 * u
    above = 0.1 * np.column_stack([np.sin(a), -np.cos(a)])  # M3 on the other side of the line
    _, th = link1_frames(m1, m2, m1 + above)
    np.testing.assert_allclose(th, a, atol=1e-12)


# ---------------------------------------------------------------------------------------
# Noisy round trips: 1 mm marker noise.

def test_periodic_round_trip_with_1mm_noise():
    m = trot(asymmetry=0.1, pitch_phase=0.7)
    t = np.arange(120) / 100.0  # one 1.2 s stride at 100 Hz, first frame not repeated
    for seed in (0, 1, 2):
        mk = synth(m, t, noise=1e-3, seed=seed, dim=2)
        f = from_markers(t, mk, periodic=True)
        assert f.kind == "fourier" and float(f.period) == pytest.approx(1.2)
        a, b = f.state(t), m.state(t)
        assert _err(a.position, b.position) < 1e-3
        assert _err(a.angle, b.angle) < math.radians(0.5)
        # Derivatives of the fit, loosely (signal ranges 0.8 m/s, 8 m/s^2, 0.55 rad/s, 5.7 rad/s^2).
        assert _err(a.velocity, b.velocity) < 0.05
        assert _err(a.acceleration, b.acceleration) < 0.5
        assert _err(a.rate, b.rate) < 0.03
        assert _err(a.angular_acceleration, b.angular_acceleration) < 0.5
        # Periodic to rounding, like the parametric trot.
        np.testing.assert_allclose(np.asarray(f.state(f.tf).acceleration),
                                   np.asarray(f.state(f.t0).acceleration), atol=1e-12)


def test_periodic_fit_over_several_strides_with_given_period_and_noise_level():
    m = trot()
    t = np.arange(300) / 100.0  # 2.5 strides
    f = from_markers(t, synth(m, t, noise=1e-3, seed=4), periodic=1.2, smoothing=1e-3)
    assert float(f.period) == 1.2
    tt = np.linspace(0.0, 3.0, 301)
    assert _err(f.state(tt).position, m.state(tt).position) < 1e-3
    assert _err(f.state(tt).angle, m.state(tt).angle) < math.radians(0.5)


def test_spline_round_trip_with_1mm_noise():
    # The sudden stop is not periodic: the fit is the quintic P-spline. 200 Hz, 1.2 s.
    m = sudden_stop()
    t = np.arange(241) / 200.0
    inner = slice(20, -20)  # the first and last 0.1 s carry the smoother's end effect
    for seed in (0, 1, 2):
        f = from_markers(t, synth(m, t, noise=1e-3, seed=seed))
        assert f.kind == "spline" and f.t0 == 0.0 and f.tf == pytest.approx(1.2)
        a, b = f.state(t), m.state(t)
        assert _err(a.position, b.position, inner) < 1e-3
        assert np.sqrt(np.mean((np.asarray(a.position) - np.asarray(b.position)) ** 2)) < 0.5e-3
        assert _err(a.angle, b.angle) < math.radians(0.5)
        # Loosely (ranges: 3.2 m/s, 10 m/s^2, 0.53 rad/s, 5.8 rad/s^2).
        assert _err(a.velocity, b.velocity, inner) < 0.05
        assert _err(a.acceleration, b.acceleration, inner) < 1.0
        assert _err(a.rate, b.rate, inner) < 0.1
        assert _err(a.angular_acceleration, b.angular_acceleration, inner) < 2.0


def test_fits_have_exact_derivatives():
    t = np.arange(240) / 200.0
    stop, stride = synth(sudden_stop(), t, noise=1e-3), synth(trot(), t, noise=1e-3)
    for f in (from_markers(t, stop), from_markers(t, stride, periodic=True)):
        tt = np.linspace(0.05, 1.15, 51)
        h = 1e-5
        p, q = f.state(tt + h), f.state(tt - h)
        s = f.state(tt)
        np.testing.assert_allclose(s.velocity, (np.asarray(p.position) - q.position) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(s.acceleration, (np.asarray(p.velocity) - q.velocity) / (2 * h), atol=1e-5)
        np.testing.assert_allclose(s.rate, (np.asarray(p.angle) - q.angle) / (2 * h), atol=1e-6)


def test_noise_free_markers_are_reproduced():
    m = trot()
    t = np.arange(120) / 100.0
    f = from_markers(t, synth(m, t), periodic=True)
    for fld in ("position", "velocity", "acceleration", "angle", "rate", "angular_acceleration"):
        np.testing.assert_allclose(getattr(f.state(t), fld), getattr(m.state(t), fld), atol=1e-9, err_msg=fld)


def test_marker_names_can_be_relabelled():
    t = np.arange(120) / 100.0
    mk = synth(trot(), t)
    renamed = {"rear": mk["M1"], "front": mk["M2"], "low": mk["M3"], "origin": mk["M4"], "other": mk["M1"]}
    f = from_markers(t, renamed, periodic=True, names=("rear", "front", "low", "origin"))
    g = from_markers(t, mk, periodic=True)
    np.testing.assert_allclose(f.state(t).angle, g.state(t).angle, atol=1e-14)


# ---------------------------------------------------------------------------------------
# Files.

def test_csv_round_trip(tmp_path):
    t = np.arange(120) / 100.0
    mk = synth(trot(), t, noise=1e-3)
    path = tmp_path / "saddle.csv"
    write_csv(path, t, mk)
    header = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")][0]
    assert header == "time,M1_x,M1_y,M1_z,M2_x,M2_y,M2_z,M3_x,M3_y,M3_z,M4_x,M4_y,M4_z"
    t2, mk2 = read_csv(path)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    assert set(mk2) == set(mk)
    for k in mk:
        np.testing.assert_allclose(mk2[k], mk[k], atol=1e-9)
    # 2-D files (no z columns) and missing cells (NaN).
    mk2d = {k: v[:, :2].copy() for k, v in mk.items()}
    mk2d["M2"][5] = np.nan
    write_csv(tmp_path / "2d.csv", t, mk2d)
    t3, mk3 = read_csv(tmp_path / "2d.csv")
    assert mk3["M1"].shape == (120, 2) and np.isnan(mk3["M2"][5]).all()
    assert np.isfinite(mk3["M2"][6]).all()


def _lab_points(markers, scale=1000.0):
    """World (x fwd, y down, z) -> a Z-up lab frame (X fwd, Y = world z, Z = -world y), mm."""
    names = list(markers)
    w = np.stack([markers[n] for n in names], axis=1)                    # (T, M, 3)
    lab = np.stack([w[..., 0], w[..., 2], -w[..., 1]], axis=0) * scale   # (3, T, M)
    return names, np.transpose(lab, (0, 2, 1))


def test_c3d_written_by_ezc3d_round_trips_to_the_csv_motion(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    t = np.arange(120) / 100.0
    mk = synth(trot(asymmetry=0.1), t, noise=1e-3, seed=5)
    # Written with ezc3d directly, in mm, in a Z-up lab frame.
    names, lab = _lab_points(mk)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(names), t.size))
    pts[:3] = lab
    c["data"]["points"] = pts
    c.write(str(tmp_path / "saddle.c3d"))
    write_csv(tmp_path / "saddle.csv", t, mk)

    tc, mc = read_c3d(tmp_path / "saddle.c3d")
    ts, ms = read_csv(tmp_path / "saddle.csv")
    np.testing.assert_allclose(tc, ts, atol=1e-12)
    for k in mk:  # C3D stores float32 mm: ~1e-7 m at these coordinates
        np.testing.assert_allclose(mc[k], ms[k], atol=2e-6)
    fc = from_markers(tc, mc, periodic=True)
    fs = from_markers(ts, ms, periodic=True)
    tt = np.linspace(0.0, 1.2, 61)
    a, b = fc.state(tt), fs.state(tt)
    assert _err(a.position, b.position) < 2e-6
    assert _err(a.angle, b.angle) < 1e-5
    assert _err(a.acceleration, b.acceleration) < 1e-3
    assert _err(a.angular_acceleration, b.angular_acceleration) < 1e-2


def test_c3d_axis_mapping_units_and_writer(tmp_path):
    pytest.importorskip("ezc3d")
    t = np.arange(30) / 50.0
    mk = synth(trot(), t, noise=0.0)
    write_c3d(tmp_path / "m.c3d", t, mk, units="m")
    t2, m2 = read_c3d(tmp_path / "m.c3d")
    np.testing.assert_allclose(t2, t, atol=1e-12)
    for k in mk:
        np.testing.assert_allclose(m2[k], mk[k], atol=1e-6)
    # A Y-up lab: world y = -lab Y, world z = -lab Z (still a rotation).
    axes = ("X", "-Y", "-Z")
    write_c3d(tmp_path / "y.c3d", t, mk, axes=axes)
    _, m3 = read_c3d(tmp_path / "y.c3d", axes=axes, labels=["M1", "M4"])
    assert set(m3) == {"M1", "M4"}
    np.testing.assert_allclose(m3["M1"], mk["M1"], atol=1e-6)
    _, raw = read_c3d(tmp_path / "y.c3d", axes=("X", "Y", "Z"))
    np.testing.assert_allclose(raw["M1"][:, 1], -mk["M1"][:, 1], atol=1e-6)
    with pytest.raises(ValueError, match="not a rotation"):
        read_c3d(tmp_path / "y.c3d", axes=("X", "-Z", "-Y"))  # left-handed
    with pytest.raises(ValueError, match="not a rotation"):
        read_c3d(tmp_path / "y.c3d", axes=("X", "Y", "Y"))
    with pytest.raises(KeyError, match="M9"):
        read_c3d(tmp_path / "y.c3d", labels=["M9"])
    with pytest.raises(FileNotFoundError, match="nothere.c3d"):
        read_c3d(tmp_path / "nothere.c3d")


def test_missing_ezc3d_gives_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d -> ImportError
    with pytest.raises(ImportError, match=r"jrider\[c3d\]"):
        read_c3d(tmp_path / "x.c3d")


@pytest.mark.parametrize("text, match", [
    ("t,M1_x,M1_y\n0,1,2\n", "first column must be 'time'"),
    ("time,M1x,M1_y\n0,1,2\n", "'M1x'"),
    ("time,M1_x,M1_y,M1_x\n0,1,2,3\n", "appears twice"),
    ("time,M1_x\n0,1\n", "M1_x and M1_y"),
    ("time,M1_x,M1_y,M1_z,M2_x,M2_y\n0,1,2,3,4,5\n", "some markers have a z column"),
    ("time,M1_x,M1_y\n0,1,2\n0.1,1\n", "line 3: 2 fields"),
    ("time,M1_x,M1_y\n0,1,abc\n", r"line 2, column 'M1_y': not a number: 'abc'"),
    ("# only a comment\n", "no header"),
    ("time,M1_x,M1_y\n", "no data rows"),
])
def test_malformed_csv_is_refused(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(MarkerFileError, match=match):
        read_csv(p)


def test_missing_csv_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.csv"):
        read_csv(tmp_path / "missing.csv")


# ---------------------------------------------------------------------------------------
# Bad input to from_markers.

@pytest.fixture
def rec():
    t = np.arange(120) / 100.0
    return t, synth(trot(), t, noise=1e-3)


def test_missing_marker_is_named(rec):
    t, mk = rec
    del mk["M3"]
    with pytest.raises(MissingMarkerError, match="missing marker 'M3'") as e:
        from_markers(t, mk)
    assert isinstance(e.value, KeyError) and isinstance(e.value, ValueError)
    assert e.value.marker == "M3"


def test_short_gap_is_filled_and_reported(rec):
    t, mk = rec
    gappy = {k: v.copy() for k, v in mk.items()}
    gappy["M2"][40:43] = np.nan
    gappy["M4"][70, 1] = np.nan
    with pytest.warns(MarkerGapWarning) as w:
        f = from_markers(t, gappy, periodic=True)
    msgs = [str(x.message) for x in w]
    assert any("'M2'" in s and "40-42" in s for s in msgs)
    assert any("'M4'" in s and "70" in s for s in msgs)
    # The filled recording still meets the noise-level accuracy against the true motion.
    truth = trot().state(t)
    assert _err(f.state(t).angle, truth.angle) < math.radians(0.5)
    assert _err(f.state(t).position, truth.position) < 1e-3


def test_long_gap_is_refused(rec):
    t, mk = rec
    mk["M1"][30:45] = np.nan
    with pytest.raises(MarkerDataError, match=r"'M1' is missing at frames 30-44 \(15 frames, more than max_gap=10\)") as e:
        from_markers(t, mk)
    assert e.value.marker == "M1" and e.value.frames[0] == 30
    # ... unless allowed
    with pytest.warns(MarkerGapWarning, match="30-44"):
        from_markers(t, mk, max_gap=15)


def test_gap_at_the_end_is_refused(rec):
    t, mk = rec
    mk["M4"][-2:] = np.nan
    with pytest.raises(MarkerDataError, match=r"'M4' is missing at frames 118-119, at the end"):
        from_markers(t, mk)


def test_non_uniform_sampling_is_refused(rec):
    t, mk = rec
    t = t.copy()
    t[50:] += 0.004
    with pytest.raises(MarkerDataError, match="non-uniform sampling.*frames 49 and 50"):
        from_markers(t, mk)


def test_non_increasing_and_non_finite_times(rec):
    t, mk = rec
    bad = t.copy()
    bad[7] = np.nan
    with pytest.raises(MarkerDataError, match="not finite at frame.*7"):
        from_markers(bad, mk)
    bad = t.copy()
    bad[10] = bad[9]
    with pytest.raises(MarkerDataError, match="between frames 9 and 10"):
        from_markers(bad, mk)


def test_too_few_samples(rec):
    t, mk = rec
    with pytest.raises(MarkerDataError, match="too few samples: 5 frames"):
        from_markers(t[:5], {k: v[:5] for k, v in mk.items()})


def test_collinear_markers_name_the_frame(rec):
    t, mk = rec
    mk["M3"][17] = 0.3 * mk["M1"][17] + 0.7 * mk["M2"][17]
    with pytest.raises(MarkerDataError, match=r"M1, M2, M3 are collinear at frame\(s\) 17 ") as e:
        from_markers(t, mk)
    assert e.value.frames == [17]
    mk["M2"][20] = mk["M1"][20]
    with pytest.raises(MarkerDataError, match="M1 and M2 coincide at frame"):
        from_markers(t, mk)


def test_wrong_shapes(rec):
    t, mk = rec
    with pytest.raises(MarkerDataError, match=r"'M2' has shape \(119, 3\)"):
        from_markers(t, dict(mk, M2=mk["M2"][:-1]))
    with pytest.raises(MarkerDataError, match=r"'M4' has shape \(120, 4\)"):
        from_markers(t, dict(mk, M4=np.zeros((120, 4))))
    with pytest.raises(MarkerDataError, match="mix 2-D and 3-D"):
        from_markers(t, dict(mk, M1=mk["M1"][:, :2]))
    with pytest.raises(MarkerDataError, match="times must be 1-D"):
        from_markers(t[:, None], mk)
    with pytest.raises(TypeError, match="mapping"):
        from_markers(t, [mk["M1"]])


def test_periodic_fit_of_non_periodic_data_warns():
    t = np.arange(240) / 200.0
    mk = synth(sudden_stop(), t, noise=1e-3)
    with pytest.warns(UserWarning, match="are the data periodic"):
        from_markers(t, mk, periodic=True)


def test_markers_out_of_the_sagittal_plane_warn(rec):
    t, mk = rec
    mk = {k: v.copy() for k, v in mk.items()}
    mk["M3"] = mk["M1"] + np.array([0.0, 0.0, 0.15])  # M3 straight out to the side
    with pytest.warns(UserWarning, match="25 deg from the world z axis"):
        from_markers(t, mk, periodic=True)


def test_clean_data_raise_no_warnings(rec):
    t, mk = rec
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from_markers(t, mk, periodic=True)
        from_markers(t, mk)
