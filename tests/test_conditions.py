"""The riding conditions (seat, stirrup, rein, gaze) and the two formulations: values
against the forward kinematics, derivatives against central differences, bad input."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _derivative_checks import assert_derivatives_match_central_differences

import jrider
from jrider.problem import conditions as _cd
from jrider.problem import functions as _fn
from jrider.problem.conditions import Conditions
from jrider.problem.core import sitting_trot, sudden_stop
from jrider.report.summary import problem_summary


@pytest.fixture(scope="module")
def ride4():
    return sitting_trot(4, formulation="riding")


def test_formulations_set_their_defaults(ride4):
    assert ride4.formulation == "riding" and ride4.conditions == Conditions.riding()
    assert ride4.limits == "every_instant"
    np.testing.assert_allclose(ride4.params.weights, jrider.problem.normalised_weights())
    assert sitting_trot(4).formulation == "riding" and sudden_stop(4).formulation == "riding"
    th = sitting_trot(4, formulation="thesis")
    assert th.formulation == "thesis" and th.limits == "every_instant"
    assert th.conditions == Conditions(stirrup="vertical", rein=False, gaze=False)
    assert np.all(np.asarray(th.params.weights) == 1.0)
    # a periodic trot repeats t0's band rows at tf: imposed once
    lay = ride4.nlp.stacked.args[0]
    np.testing.assert_allclose(lay.band_times, [0.0, 0.3, 0.6, 0.9], atol=1e-12)


def test_condition_values_are_the_forward_kinematics(ride4):
    times = np.array([0.111, 0.5, 0.87])
    q = ride4.with_path_times(times)
    p, lay = q.params, q.nlp.stacked.args[0]
    a = jnp.asarray(np.random.default_rng(3).normal(size=q.n_params) * 0.05)
    u = np.asarray(_fn.band_rows(lay, a, p))
    t = np.concatenate([[q.t0], times])
    ev = q.evaluate(a, t)
    fk = jrider.forward_kinematics(p.model, ev.base, ev.theta, ev.theta_dot, ev.theta_ddot)
    rel = lambda x: np.asarray(x) - np.asarray(ev.base.position)[:, None, :]
    com = np.asarray(jrider.rider_com_offset(p.model, ev.base.angle, ev.theta))
    foot = rel(fk.com_position)[:, 3]
    K, scale = q.path_slots, _fn.EQUALITY_SCALE
    drift = u[:3 * K].reshape(3, K)[:, :3] * scale
    np.testing.assert_allclose(drift[0], com[1:, 0] - com[0, 0], atol=1e-13)
    np.testing.assert_allclose(drift[1], foot[1:, 0] - foot[0, 0], atol=1e-13)
    np.testing.assert_allclose(drift[2], foot[1:, 1] - foot[0, 1], atol=1e-13)
    np.testing.assert_array_equal(u[:3 * K].reshape(3, K)[:, 3:], 0.0)        # void slots
    # the bands at the grid (t0 .. 0.9) then the path times
    n_g = lay.band_times.size
    ang = np.asarray(ev.base.angle)
    c, s = np.cos(ang), np.sin(ang)
    bit = np.asarray(p.rein_bit)
    bit_world = np.stack([c * bit[0] - s * bit[1], s * bit[0] + c * bit[1]], axis=1)
    wrist = rel(fk.joint_position)[:, jrider.data.JOINT_NAMES.index("F")]
    dist = np.linalg.norm(wrist - bit_world, axis=1)
    rein = u[3 * K:].reshape(2, n_g + K)
    np.testing.assert_allclose(rein[0, n_g:n_g + 3] * _cd.POSITION_SCALE, dist[1:] - float(p.rein_length), atol=1e-13)
    pitch = np.asarray(fk.link_angle)[:, 10]
    np.testing.assert_allclose(rein[1, n_g:n_g + 3] * _cd.GAZE_SCALE, pitch[1:] - float(p.gaze_pitch), atol=1e-13)
    # the bounds: the band over the scale, per row
    c_all = np.asarray(_fn.band_bounds(lay, p))
    np.testing.assert_allclose(c_all[3 * K:].reshape(2, -1)[:, 0],
                               [float(p.rein_band) / _cd.POSITION_SCALE, float(p.gaze_band) / _cd.GAZE_SCALE])


def test_default_references_are_the_boundary_posture(ride4):
    p = ride4.params
    ev = ride4.evaluate(ride4.initial_guess(), np.array([0.0]))
    th0 = np.asarray(p.posture)[None]
    ang0 = np.asarray(ev.base.angle)
    d = float(_cd.rein_distance(p.model, ang0, th0, p.rein_bit)[0])
    assert d == pytest.approx(_cd.DEFAULT_REIN_LENGTH, abs=1e-12)
    assert float(p.rein_length) == pytest.approx(_cd.DEFAULT_REIN_LENGTH)
    assert float(_cd.head_pitch(p.model, ang0, th0)[0]) == pytest.approx(float(p.gaze_pitch), abs=1e-12)
    # a bit given: the rein keeps its default length; a fixed boundary posture must then
    # hold the rein itself
    bit = np.asarray(p.rein_bit) + [0.002, 0.003]
    q = sitting_trot(4, formulation="riding", rein_bit=bit)
    assert float(q.params.rein_length) == pytest.approx(_cd.DEFAULT_REIN_LENGTH)
    sudden_stop(4, formulation="riding", rein_bit=bit)                  # 3.6 mm: inside
    with pytest.raises(ValueError, match="boundary posture puts the wrist"):
        sudden_stop(4, formulation="riding", rein_bit=np.asarray(p.rein_bit) + [0.05, 0.0])


def test_riding_derivatives_match_central_differences(ride4):
    q = ride4.with_path_times([0.111, 0.5, 0.87])
    p, nlp = q.params, q.nlp
    a = assert_derivatives_match_central_differences(nlp, p)
    # and the stack is the problem's own functions: g's band part is band_rows - bounds
    lay = nlp.stacked.args[0]
    g = np.asarray(nlp.inequality(jnp.asarray(a), p))
    u = np.asarray(_fn.band_rows(lay, jnp.asarray(a), p))
    c = np.asarray(_fn.band_bounds(lay, p))
    band = np.asarray(_fn.split_inequality(lay, jnp.asarray(g))[1])
    np.testing.assert_allclose(band, np.concatenate([u - c, -u - c]), atol=1e-12)


def test_band_derivatives_equal_automatic_differentiation(ride4):
    """The band rows' structured Jacobian and weighted Hessian (per-time tangents mapped
    by joint blocks) against jax.jacfwd and jax.hessian of functions.band_rows, with
    live and void path slots, at other rider masses."""
    from jrider.problem import derivatives as _dv
    q = ride4.with_path_slots(8)
    t = np.asarray(q.params.path_times).copy()
    t[:5] = [0.05, 0.31, 0.5, 0.77, 1.13]                  # 3 slots stay void (at t0)
    p = q.params.replace(path_times=jnp.asarray(t),
                         model=q.params.model.replace(mass=q.params.model.mass * 1.1))
    dd = q.nlp.stacked_derivatives.args[0]
    lay, nb = dd.layout, dd.layout.n_band
    rng = np.random.default_rng(5)
    a = jnp.asarray(rng.normal(size=q.n_params) * 0.05)
    w = jnp.asarray(rng.normal(size=2 * nb))
    u, J = jax.jit(lambda x: _dv._band_jacobian(dd, x, p))(a)
    H = jax.jit(lambda x: _dv._band_hessian(dd, x, p, w))(a)
    band = lambda x: _fn.band_rows(lay, x, p)
    J_r = jax.jit(jax.jacfwd(band))(a)
    H_r = jax.jit(jax.hessian(lambda x: jnp.dot(w[:nb] - w[nb:], band(x))))(a)
    assert J.shape == (nb, q.n_params) and H.dtype == jnp.float64
    np.testing.assert_allclose(u, band(a), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(J, J_r, rtol=1e-11, atol=1e-12 * float(jnp.max(jnp.abs(J_r))))
    np.testing.assert_allclose(H, H_r, rtol=1e-11, atol=1e-12 * float(jnp.max(jnp.abs(H_r))))
    assert float(jnp.max(jnp.abs(J_r))) > 0 and float(jnp.max(jnp.abs(H_r))) > 0


def test_the_report_and_the_summary_list_every_condition(ride4):
    rep = ride4.report(ride4.initial_guess())
    assert [v.name for v in rep["equalities"]] == ["rider CoM x - M4 x", "foot CoM x - M4 x",
                                                   "foot CoM y - M4 y"]
    assert [v.name for v in rep["bands"]] == ["wrist-to-bit distance - rein length",
                                              "head pitch - gaze pitch"]
    s = problem_summary(ride4)
    assert s["formulation"] == "riding"
    assert set(s["conditions"]) >= {"seat", "stirrup", "rein", "gaze"}
    assert all(s["conditions"][k]["imposed"] for k in ("seat", "stirrup", "rein", "gaze"))
    assert s["conditions"]["stirrup"]["form"] == "vector"
    assert s["conditions"]["rein"]["band_m"] == pytest.approx(7.5e-3)
    assert s["conditions"]["gaze"]["band_deg"] == pytest.approx(10.0)
    th = problem_summary(sitting_trot(4, formulation="thesis"))["conditions"]
    assert not th["rein"]["imposed"] and not th["gaze"]["imposed"] and th["stirrup"]["form"] == "vertical"


@pytest.mark.parametrize("kw, match", [
    (dict(rein_band=0.0), "rein_band"), (dict(gaze_band=-0.1), "gaze_band"),
    (dict(rein_length=float("nan")), "rein_length"), (dict(formulation="comfort"), "unknown formulation"),
    (dict(rein_bit=[3.0, 0.0]), "cannot reach"), (dict(rein_bit=[0.5]), "rein_bit"),
    (dict(conditions="riding"), "Conditions")])
def test_bad_conditions_are_clear_errors(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        sitting_trot(4, **{"formulation": "riding", **kw})


def test_unknown_condition_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown stirrup"):
        Conditions(stirrup="both")
    with pytest.raises(TypeError, match="rein"):
        Conditions(rein="yes")
    with pytest.raises(TypeError, match="unexpected keyword"):
        Conditions(reins=True)


def test_conditions_switch_their_rows():
    base = sitting_trot(4, conditions=Conditions(rein=False, gaze=False), limits="grid", formulation="thesis")
    lay = base.nlp.stacked.args[0]
    assert lay.n_band == 0 and lay.conditions.drifts == ("seat x", "stirrup x", "stirrup y")
    off = sitting_trot(4, conditions=Conditions(stirrup="off", rein=False, gaze=False), limits="grid",
                       formulation="thesis")
    n = lambda q: q.nlp.equality(q.initial_guess(), q.params).size
    assert n(off) * 3 == n(base)
    stop = sudden_stop(4, formulation="riding")
    assert stop.conditions == Conditions.riding() and stop.nlp.stacked.args[0].n_band > 0
    assert math.isfinite(float(stop.params.gaze_pitch))


# ------------------------------------------------------------------ the smoothing term
def test_smoothing_term_is_the_integral_of_squared_accelerations(ride4):
    """smoothing sum_j int theta''_j^2 dt against Simpson's rule on each piece (exact:
    theta'' of a cubic is linear, its square quadratic), and J = the 12 terms + it."""
    assert ride4.smoothing
    assert float(ride4.params.smoothing) == jrider.problem.core.DEFAULT_SMOOTHING
    a = jnp.asarray(np.random.default_rng(3).normal(size=ride4.n_params) * 0.1)
    knots = np.asarray(ride4.spec.knots)
    t = np.sort(np.concatenate([knots, 0.5 * (knots[1:] + knots[:-1])]))
    G, H = ride4.spec.design_matrices(t, orders=(2,))[0]
    p = ride4.params
    b = np.asarray(jrider.problem.parameterisation.boundary_values(p.posture, p.rate, p.acceleration))
    acc2 = np.sum((np.asarray(G) @ np.asarray(a) + np.asarray(H) @ b.reshape(-1)).reshape(t.size, 10) ** 2, axis=1)
    h = np.diff(knots)
    integral = np.sum(h / 6.0 * (acc2[0:-1:2] + 4.0 * acc2[1::2] + acc2[2::2]))
    np.testing.assert_allclose(float(ride4.smoothing_term(a)), float(p.smoothing) * integral, rtol=1e-12)
    np.testing.assert_allclose(float(ride4.objective(a)),
                               float(np.sum(ride4.cost_terms(a)) + ride4.smoothing_term(a)), rtol=1e-12)


def test_thesis_has_no_smoothing_term_and_a_bad_weight_is_named():
    th = sitting_trot(4, formulation="thesis")
    assert not th.smoothing and th.layout.n_residual == 13 * th.layout.n_quadrature
    assert float(th.smoothing_term(th.initial_guess())) == 0.0
    assert problem_summary(th)["smoothing"] == 0.0
    with pytest.raises(ValueError, match="smoothing"):
        sitting_trot(4, formulation="riding", smoothing=-1e-4)
    with pytest.raises(ValueError, match="smoothing"):
        sitting_trot(4, formulation="riding", smoothing=float("inf"))
