"""Parametric saddle motions: periodicity, exact derivatives, stop profile, JAX transforms."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jrider  # noqa: F401  (float64)
from jrider.physics.types import BaseState
from jrider.saddle import (
    SaddleMotion,
    canter,
    data,
    fourier_motion,
    peak_deceleration,
    spline_motion,
    sudden_stop,
    trot,
    walk,
)

FIELDS = BaseState._fields


def _np(state):
    return {f: np.asarray(getattr(state, f)) for f in FIELDS}


@pytest.mark.parametrize("make", [trot, walk, canter])
def test_periodic_gaits_repeat_after_one_period(make):
    m = make(asymmetry=0.1, pitch_phase=0.3)
    T = float(m.period)
    t = np.array([0.0, 0.137, 0.6, 1.05, 7.3])
    a, b = _np(m.state(t)), _np(m.state(t + T))
    for f in FIELDS:
        if f == "position":
            # Forward progression is the one non-periodic part: exactly speed * period.
            np.testing.assert_allclose(b[f][:, 0] - a[f][:, 0], float(m.params["trend"][0]) * T,
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(b[f][:, 1], a[f][:, 1], rtol=0, atol=1e-12)
        else:
            np.testing.assert_allclose(b[f], a[f], rtol=0, atol=1e-12, err_msg=f)


def test_trot_state_at_t0_equals_tf():
    m = trot()
    assert m.t0 == 0.0 and float(m.tf) == pytest.approx(1.2)
    a, b = _np(m.state(m.t0)), _np(m.state(m.tf))
    for f in FIELDS:
        if f != "position":
            np.testing.assert_allclose(b[f], a[f], rtol=0, atol=1e-12, err_msg=f)
    np.testing.assert_allclose(b["position"][1], a["position"][1], atol=1e-12)


def test_trot_defaults_match_documented_numbers():
    m = trot()
    t = np.linspace(0.0, 1.2, 2401)
    st = _np(m.state(t))
    assert m.period == pytest.approx(1.2)
    assert (st["position"][-1, 0] - st["position"][0, 0]) / 1.2 == pytest.approx(3.0, abs=1e-12)
    y = st["position"][:, 1]
    assert y.max() - y.min() == pytest.approx(data.TROT["vertical_range"], rel=1e-6)
    # Two beats per period: the vertical motion has two minima and two maxima per stride.
    up = -y[:-1]
    peaks = np.sum((up > np.roll(up, 1)) & (up > np.roll(up, -1)))
    assert peaks == 2
    # t = 0 is the lowest point of the saddle (y down: y is largest).
    assert np.argmax(y[:-1]) == 0
    th = st["angle"]
    assert th.max() - th.min() == pytest.approx(math.radians(3.0), rel=1e-6)
    assert st["position"].dtype == np.float64


def test_walk_four_beats_canter_three_beats():
    # Dominant vertical harmonic 2 (walk) and 1 (canter), with a beat harmonic 4 and 3.
    w, c = walk(), canter()
    assert w.params["cos"].shape[1] == 4 and c.params["cos"].shape[1] == 3
    amp_w = np.hypot(w.params["cos"][1], w.params["sin"][1])
    amp_c = np.hypot(c.params["cos"][1], c.params["sin"][1])
    assert np.argmax(amp_w) == 1 and amp_w[3] > 0 and amp_w[0] == 0 and amp_w[2] == 0
    assert np.argmax(amp_c) == 0 and amp_c[2] > 0 and amp_c[1] == 0
    assert float(w.params["trend"][0]) == pytest.approx(1.6)
    assert float(c.params["trend"][0]) == pytest.approx(5.0)


def _fd_check(m, t, h=1e-5):
    """Central differences of position/velocity (and angle/rate) vs the analytic values."""
    p, v, a = (_np(m.state(t + d)) for d in (0.0, h, -h))
    for f, df in (("position", "velocity"), ("velocity", "acceleration"),
                  ("angle", "rate"), ("rate", "angular_acceleration")):
        fd = (v[f] - a[f]) / (2 * h)
        scale = np.abs(p[df]).max() + 1.0
        np.testing.assert_allclose(p[df], fd, rtol=0, atol=1e-7 * scale, err_msg=f"d/dt {f}")


def _spline_example():
    """A C4 quintic spline (random data interpolated by scipy) in PPoly form."""
    from scipy.interpolate import make_interp_spline
    rng = np.random.default_rng(3)
    x = np.linspace(0.0, 1.2, 9)
    spl = make_interp_spline(x, rng.standard_normal((9, 3)), k=5)
    breaks = np.unique(spl.t)
    coefs = np.stack([spl(breaks[:-1], nu=5 - j) / math.factorial(5 - j) for j in range(6)])
    return spline_motion(breaks, coefs)


@pytest.mark.parametrize("make", [trot, walk, canter, sudden_stop,
                                  lambda: sudden_stop(fade=0.3, asymmetry=0.2), _spline_example])
def test_derivatives_match_finite_differences(make):
    m = make()
    t = np.linspace(0.013, 1.187, 97)
    _fd_check(m, t)


def test_spline_piece_evaluation_matches_scipy_ppoly():
    from scipy.interpolate import PPoly
    m = _spline_example()
    t = np.linspace(-0.1, 1.3, 53)  # includes extrapolation beyond both ends
    st = _np(m.state(t))
    c = np.asarray(m.params["coefs"])
    for ch, (f, df, ddf) in enumerate([("position", "velocity", "acceleration")] * 2
                                      + [("angle", "rate", "angular_acceleration")]):
        pp = PPoly(c[:, :, ch], np.asarray(m.params["breaks"]))
        col = (slice(None), ch) if ch < 2 else (slice(None),)
        np.testing.assert_allclose(st[f][col], pp(t), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(st[df][col], pp(t, 1), rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(st[ddf][col], pp(t, 2), rtol=1e-12, atol=1e-9)


def test_sudden_stop_profile():
    m = sudden_stop()
    trot_m = trot()
    assert m.t0 == 0.0 and m.tf == 1.2 and m.period is None
    # Exactly the trot before the window [0.3, 0.9] s, exactly at rest after it.
    t_before = np.linspace(0.0, 0.299, 20)
    a, b = _np(m.state(t_before)), _np(trot_m.state(t_before))
    for f in FIELDS:
        np.testing.assert_allclose(a[f], b[f], rtol=0, atol=1e-12, err_msg=f)
    after = _np(m.state(np.linspace(0.9, 1.2, 20)))
    for f in ("velocity", "acceleration", "rate", "angular_acceleration"):
        np.testing.assert_allclose(after[f], 0.0, atol=1e-12, err_msg=f)
    np.testing.assert_allclose(after["position"], np.broadcast_to(after["position"][0], (20, 2)), atol=1e-12)
    # Mean motion (no surge): peak deceleration 1.875 * speed / duration at t = 0.6 s, and
    # the stopping distance speed * duration / 2.
    calm = sudden_stop(surge_range=0.0)
    t = np.linspace(0.0, 1.2, 1201)
    st = _np(calm.state(t))
    assert float(peak_deceleration(calm)) == pytest.approx(1.875 * 3.0 / 0.6)
    assert st["acceleration"][:, 0].min() == pytest.approx(-1.875 * 3.0 / 0.6, rel=1e-9)
    assert t[np.argmin(st["acceleration"][:, 0])] == pytest.approx(0.6, abs=1e-9)
    x_stop = st["position"][-1, 0]
    assert x_stop == pytest.approx(3.0 * 0.3 + 3.0 * 0.6 / 2, rel=1e-12)
    # C2 at the window's ends: velocity and acceleration continuous.
    for te in (0.3, 0.9):
        l, r = _np(m.state(te - 1e-9)), _np(m.state(te + 1e-9))
        for f in ("velocity", "acceleration", "rate", "angular_acceleration"):
            np.testing.assert_allclose(l[f], r[f], atol=1e-6, err_msg=f"{f} at {te}")


def test_sudden_stop_peak_deceleration_override():
    m = sudden_stop(peak_deceleration=5.0)
    assert float(m.params["duration"]) == pytest.approx(1.875 * 3.0 / 5.0)
    assert float(peak_deceleration(m)) == pytest.approx(5.0)
    with pytest.raises(TypeError, match="either duration or peak_deceleration"):
        sudden_stop(peak_deceleration=5.0, duration=0.5)


def test_unknown_override_is_refused():
    with pytest.raises(TypeError, match="vertical_rnage"):
        trot(vertical_rnage=0.05)
    with pytest.raises(TypeError, match="beat_ratio"):
        trot(beat_ratio=0.1)  # a walk/canter parameter


def test_motion_is_a_pytree_with_static_kind():
    a, b = trot(), trot(speed=2.6, vertical_range=0.07)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    assert all(x.dtype == jnp.float64 for x in jax.tree_util.tree_leaves(a))
    assert jax.tree_util.tree_structure(a) != jax.tree_util.tree_structure(sudden_stop())
    with pytest.raises(ValueError, match="unknown SaddleMotion kind"):
        SaddleMotion("bogus", {})


def test_jit_vmap_over_parameters_without_recompiling():
    t = jnp.linspace(0.0, 1.2, 13)
    traces = []

    @jax.jit
    def heave(ranges):
        traces.append(1)  # runs only while tracing
        return jax.vmap(lambda r: trot(vertical_range=r).state(t).position[:, 1])(ranges)

    r1 = heave(jnp.array([0.05, 0.075, 0.08]))
    r2 = heave(jnp.array([0.06, 0.07, 0.09]))
    assert len(traces) == 1
    assert r1.dtype == jnp.float64 and r1.shape == (3, 13)
    np.testing.assert_allclose(r1[1], np.asarray(trot().state(t).position[:, 1]), atol=1e-15)
    np.testing.assert_allclose(np.ptp(np.asarray(r2), axis=1), [0.06, 0.07, 0.09], rtol=1e-12)

    # vmap over a batch of motions (a stacked pytree) under one jit.
    motions = [trot(speed=s, pitch_range=p) for s, p in ((2.6, 0.02), (3.0, 0.05), (3.6, 0.08))]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *motions)
    st = jax.jit(jax.vmap(lambda m: m.state(t)))(batch)
    assert st.acceleration.shape == (3, 13, 2) and st.acceleration.dtype == jnp.float64
    for i, m in enumerate(motions):
        np.testing.assert_allclose(st.angle[i], m.state(t).angle, atol=1e-15)


def test_grad_through_parameters():
    t = jnp.linspace(0.0, 1.2, 25)

    def peak_vertical_acc(r, speed):
        m = sudden_stop(vertical_range=r, speed=speed)
        return jnp.sum(m.state(t).acceleration ** 2)

    g = jax.grad(peak_vertical_acc, argnums=(0, 1))(0.075, 3.0)
    eps = 1e-6
    fd0 = (peak_vertical_acc(0.075 + eps, 3.0) - peak_vertical_acc(0.075 - eps, 3.0)) / (2 * eps)
    fd1 = (peak_vertical_acc(0.075, 3.0 + eps) - peak_vertical_acc(0.075, 3.0 - eps)) / (2 * eps)
    assert float(g[0]) == pytest.approx(float(fd0), rel=1e-6)
    assert float(g[1]) == pytest.approx(float(fd1), rel=1e-6)


def test_state_broadcasts_over_time_shapes():
    m = trot()
    for shape in [(), (5,), (2, 3)]:
        t = jnp.full(shape, 0.4)
        st = m.state(t)
        assert st.position.shape == shape + (2,) and st.angle.shape == shape
        assert st.rate.shape == shape and st.acceleration.shape == shape + (2,)


def test_fourier_motion_validates_shapes():
    with pytest.raises(ValueError, match=r"\(3, H\)"):
        fourier_motion(1.0, np.zeros(3), np.zeros(3), np.zeros((2, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="coefs"):
        spline_motion(np.linspace(0, 1, 4), np.zeros((4, 2, 3)))


def test_plot_saddle_kinematics(tmp_path):
    from matplotlib.figure import Figure

    from jrider.plotting import plot_saddle_kinematics
    m = trot()
    fig = plot_saddle_kinematics(m, 0.0, 1.2, n=121)
    assert isinstance(fig, Figure)
    axes = fig.axes
    assert len(axes) == 8
    # The vertical column draws up = -y, so that up is drawn upward.
    t = np.linspace(0.0, 1.2, 121)
    y = np.asarray(m.state(t).position[:, 1])
    line = axes[1].lines[0]
    np.testing.assert_allclose(line.get_ydata(), -y)
    assert "up" in axes[1].get_ylabel()
    assert "rad/s" in axes[6].get_ylabel()
    fig.savefig(tmp_path / "saddle.png", dpi=50)
    assert (tmp_path / "saddle.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="tf > t0"):
        plot_saddle_kinematics(m, 1.0, 0.5)
