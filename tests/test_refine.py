"""Limits at every instant: the traced path times, their rows and derivatives, and the
refinement (jrider.refine) that adds them until a dense check holds."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _derivative_checks import assert_derivatives_match_central_differences

from jrider.problem import functions as _fn
from jrider.problem.core import PATH_SLOTS, sitting_trot, sudden_stop
from jrider.problem.parameterisation import PiecewisePolynomial
from jrider.problem.refine import Tolerances, dense_excess, refine, violating_times


@pytest.fixture(scope="module")
def trot4():
    return sitting_trot(4, formulation="thesis")


@pytest.fixture(scope="module")
def refined4(trot4):
    return refine(trot4, tolerances=Tolerances())


def test_defaults_are_every_instant():
    p = sitting_trot(4, formulation="thesis")
    assert p.limits == "every_instant" and p.path_slots == PATH_SLOTS
    assert p.angle_bounds.mode == "hull" and p.spec.boundary[0].kind == "periodic"
    s = sudden_stop(4, formulation="thesis")
    assert s.limits == "every_instant" and s.spec.boundary[0].kind == "fixed"
    g = sitting_trot(4, formulation="thesis", limits="grid")
    assert g.path_slots == 0 and g.angle_bounds.mode == "grid"
    assert g.spec.boundary[0].kind == "fixed_periodic"


@pytest.mark.parametrize("bad", ["everywhere", "knots", None])
def test_unknown_limits_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="unknown limits"):
        sitting_trot(4, formulation="thesis", limits=bad)


@pytest.mark.parametrize("kw, match", [
    (dict(angle=0.0), "angle"), (dict(torque=-0.1), "torque"),
    (dict(position=float("nan")), "position"), (dict(step=float("inf")), "step")])
def test_tolerances_must_be_positive_and_finite(kw, match):
    with pytest.raises(ValueError, match=match):
        Tolerances(**kw)


def test_bad_refine_arguments_fail_before_any_solve(trot4):
    with pytest.raises(TypeError, match="Tolerances"):
        refine(trot4, tolerances=0.1)
    with pytest.raises(ValueError, match="max_rounds"):
        refine(trot4, max_rounds=0)
    with pytest.raises(ValueError, match="path times must lie"):
        trot4.with_path_times([0.5, 1.3])
    with pytest.raises(ValueError, match="position_band"):
        trot4.with_params(position_band=-1e-3)


@pytest.mark.parametrize("boundary", ["fixed_periodic", "periodic"])
def test_traced_design_matrices_equal_the_static_ones(boundary):
    spec = PiecewisePolynomial(n_pieces=5, boundary=boundary)
    t = np.array([0.0, 0.13, 0.24, 0.6, 0.96, 1.1999, 1.2])
    traced = jax.jit(spec.traced_design_matrices)(jnp.asarray(t))
    for (G, H), (Gt, Ht) in zip(spec.design_matrices(t), traced):
        np.testing.assert_allclose(Gt, G, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Ht, H, rtol=0, atol=1e-13)


def test_path_times_keep_the_structure_and_double_the_slots_once(trot4):
    q = trot4.with_path_times(np.linspace(0.05, 1.15, 10))
    assert q.path_slots == PATH_SLOTS and q.nlp.stacked is trot4.nlp.stacked   # no recompile
    # ... and the same abstract values (a weak-typed leaf would recompile the solver)
    avals = lambda p: [(x.shape, x.dtype, x.weak_type) for x in jax.tree.leaves(p)]
    assert avals(q.params) == avals(trot4.params)
    np.testing.assert_allclose(q.path_times, np.linspace(0.05, 1.15, 10))
    r = q.with_path_times(np.linspace(0.05, 1.15, PATH_SLOTS + 1))
    assert r.path_slots == 2 * PATH_SLOTS and r.nlp.stacked is not trot4.nlp.stacked
    again = q.with_path_times(np.linspace(0.01, 1.1, PATH_SLOTS + 3))
    assert again.nlp.stacked is r.nlp.stacked                                  # kept


def test_path_rows_are_the_limits_at_the_path_times(trot4):
    times = np.array([0.111, 0.5, 0.87])
    q = trot4.with_path_times(times)
    a = jnp.asarray(np.random.default_rng(3).normal(size=q.n_params) * 0.05)
    g = np.asarray(q.nlp.inequality(a, q.params))
    n_t = 10 * (trot4.grid.size + q.path_slots)
    half = n_t + 2 * q.path_slots
    ev = q.evaluate(a, np.concatenate([[q.t0], times]))
    T = np.asarray(ev.torques[1:]) / np.asarray(q.params.torque_limits)
    # torque rows: joint-major over grid then path times; void slots are -1
    tq = g[:n_t].reshape(10, -1)[:, trot4.grid.size:]
    np.testing.assert_allclose(tq[:, :3], T.T - 1.0, atol=1e-12)
    np.testing.assert_array_equal(tq[:, 3:], -1.0)
    # position bands: |drift| / 1 cm minus band / 1 cm, void slots at -band / 1 cm
    c = float(q.params.position_band) / _fn.EQUALITY_SCALE
    xc = np.asarray(ev.rider_com[:, 0])
    band = g[n_t:half]
    np.testing.assert_allclose(band[:3], (xc[1:] - xc[0]) / _fn.EQUALITY_SCALE - c, atol=1e-12)
    np.testing.assert_allclose(band[3:q.path_slots], -c, atol=0)
    np.testing.assert_allclose(g[half:half + n_t], -g[:n_t] - 2.0, atol=1e-12)   # +- pairs
    np.testing.assert_allclose(g[half + n_t:], -band - 2 * c, atol=1e-12)


def test_path_rows_derivatives_match_central_differences(trot4):
    q = trot4.with_path_times([0.111, 0.5, 0.87])
    assert_derivatives_match_central_differences(q.nlp, q.params)


def test_violating_times_are_the_peaks_beyond_tolerance(trot4):
    a = jnp.asarray(np.random.default_rng(5).normal(size=trot4.n_params) * 0.05)
    tol = Tolerances()
    t = violating_times(trot4, a, tol)
    rep = trot4.report(a)
    worst = max(rep["equalities"] + rep["torques"], key=lambda v: v.amount)
    assert worst.amount > tol.torque and np.any(np.isclose(t, worst.time))
    assert np.all(np.diff(t) > 0) and t.min() >= trot4.t0 and t.max() <= trot4.tf


def test_dense_check_traces_once_for_every_number_of_path_slots(monkeypatch):
    """The dense check of a refined sweep's members (in slot buckets of 0, 8, 16, ...
    path slots) evaluates the motion with one program: the path times do not enter."""
    from jrider.problem import conditions as _cd
    from jrider.problem import trajectory as _tr
    from jrider.problem.refine import check
    traces = []

    def counted(name, fn, **kw):
        def f(*args):
            traces.append(name)
            return fn(*args)
        return jax.jit(f, **kw)

    monkeypatch.setattr(_tr, "_evaluate_jit", counted("evaluate", _tr._evaluate_impl))
    monkeypatch.setattr(_cd, "_quantities_jit", counted("conditions", _cd._quantities, static_argnums=0))
    p = sitting_trot(4)              # the riding conditions: drifts and bands checked too
    a = np.random.default_rng(2).normal(size=p.n_params) * 0.01
    base = check(p.with_path_slots(0), a)
    assert sorted(traces) == ["conditions", "evaluate"]
    for K in (8, 16):
        chk = check(p.with_path_slots(K).with_path_times([0.1, 0.2]), a)
        assert chk.excess == base.excess
    assert sorted(traces) == ["conditions", "evaluate"]


def test_dense_grid_design_is_built_once_and_is_the_design(monkeypatch, trot4):
    """Checks of one problem build the dense grid's design maps once; the kept maps are
    spec.design_matrices at that grid, and another grid gets its own."""
    from jrider.problem import trajectory as _tr
    from jrider.problem.refine import check
    built = []
    design = type(trot4.spec).design_matrices

    def counted(spec, times, *args):
        built.append(np.size(times))
        return design(spec, times, *args)

    _tr.design_at.cache_clear()
    monkeypatch.setattr(type(trot4.spec), "design_matrices", counted)
    a = np.random.default_rng(3).normal(size=trot4.n_params) * 0.01
    first = check(trot4, a)
    for _ in range(3):
        assert check(trot4, a).excess == first.excess
    assert built == [1201]
    t = np.linspace(trot4.t0, trot4.tf, 1201)
    kept = _tr.design_at(trot4.spec, t.tobytes())
    for m, ref in zip(kept, design(trot4.spec, t)):
        np.testing.assert_array_equal(np.asarray(m.G), ref.G)
        np.testing.assert_array_equal(np.asarray(m.H), ref.H)
    ev = _tr.evaluate(trot4.spec, t[::10], a, trot4.params)
    assert built == [1201, 121] and ev.theta.shape == (121, 10)
    _tr.design_at.cache_clear()


def test_refinement_terminates_and_then_holds_on_the_dense_grid(trot4, refined4):
    tol = Tolerances()
    res = refined4
    assert res.converged, [r._asdict() for r in res.rounds]
    assert len(res.rounds) >= 2 and res.rounds[-1].added == 0
    # an independent dense check on the report's own 1 ms grid
    rep = res.problem.report(res.solution.params, step=tol.step)
    assert rep["max_angle_violation_rad"] <= tol.angle
    assert rep["max_torque_violation_Nm"] <= tol.torque
    assert rep["max_equality_violation_m"] <= tol.position
    assert dense_excess(res.problem, res.solution.params).position == pytest.approx(
        rep["max_equality_violation_m"])
    # the first round, on the knots only, broke the position conditions between them
    assert res.rounds[0].excess.position > tol.position
    assert res.problem.path_times.size == res.rounds[-1].path_times
    assert math.isfinite(res.rounds[-1].objective)


def test_a_later_round_warm_started_takes_fewer_iterations(trot4, refined4):
    """The last round's problem from the first round's solution: warm (as refine's later
    rounds are with warm_start=True) it reaches the cold solve's optimum in fewer
    iterations here; refine(warm_start=True) reaches refine's optimum."""
    from jrider.solver import Status, solve
    first = solve(trot4)
    last = refined4.problem
    cold = solve(last, x0=first.params)
    warm = solve(last, x0=first.params, warm_start=True)
    assert int(cold.status) == int(warm.status) == Status.CONVERGED
    np.testing.assert_allclose(warm.objective, cold.objective, rtol=1e-8)
    assert int(warm.inner_iterations) < int(cold.inner_iterations)
    again = refine(trot4, warm_start=True)
    assert again.converged and len(again.rounds) == len(refined4.rounds)
    np.testing.assert_allclose(again.solution.objective, refined4.solution.objective, rtol=1e-8)
    with pytest.raises(TypeError, match="warm_start"):
        refine(trot4, warm_start="yes")


def test_hull_rows_are_kept_once(trot4):
    # the Bernstein coefficients at a knot, shared by the pieces on either side (and at
    # t0 and tf of a periodic trot), are one row each: copies make active sets degenerate
    A = np.asarray(trot4.nlp.linear_A)
    half = A[:A.shape[0] // 2]
    assert np.unique(np.round(half, 10), axis=0).shape[0] == half.shape[0]
    spec = trot4.spec
    # 4 coefficients per piece, one shared at each of the 4 knots of the periodic circle
    assert half.shape[0] == spec.n_joints * spec.n_pieces * spec.degree


def test_refine_sweep_is_refine_member_by_member(trot4, refined4):
    """Two weightings refined in one sweep a round: each member's result is jrider.refine
    of that member (the same rounds, objective and hold), its path times its own."""
    from jrider.sweep import refine_sweep
    W = np.stack([np.ones(12), np.linspace(0.5, 2.0, 12)])
    res = refine_sweep(trot4, weights=W, schedule="queue", slot_buckets=False)
    assert res.sweep.size == 2 and res.holds.shape == (2,)
    for i in range(2):              # (member 0 has trot4's own unit weights)
        one = refined4 if i == 0 else refine(trot4.with_params(weights=W[i]))
        assert bool(res.holds[i]) == one.holds and int(res.rounds[i]) == len(one.rounds)
        assert res.sweep.status[i] == one.status.name
        np.testing.assert_allclose(res.sweep.solution.objective[i], one.solution.objective, rtol=1e-9)
        pt = np.asarray(res.sweep.params.path_times)[i]
        np.testing.assert_allclose(np.sort(pt[pt > trot4.t0]), one.problem.path_times, atol=1e-12)
    assert res.converged.all()
    with pytest.raises(ValueError, match="path_times"):
        refine_sweep(trot4, weights=W, overrides={"path_times": np.zeros((2, PATH_SLOTS))})
    with pytest.raises(TypeError, match="slot_buckets"):
        refine_sweep(trot4, weights=W, slot_buckets="yes")


def test_refine_sweep_in_slot_buckets_reaches_the_same_optima(trot4):
    """Each member in the fewest path slots that hold its times (the first round in none):
    the same verdicts and optima as in the problem's own slots, and each member's result,
    widened to the widest bucket, is a first-order point of that structure's NLP (its void
    slots' rows inactive, with zero multipliers)."""
    from jrider.sweep import refine_sweep, slot_bucket
    from jrider.sweep.batch import member_params
    W = np.stack([np.ones(12), np.linspace(0.5, 2.0, 12), np.linspace(2.0, 0.5, 12)])
    one = refine_sweep(trot4, weights=W, schedule="queue", slot_buckets=False)
    res = refine_sweep(trot4, weights=W, schedule="queue")
    assert res.converged.all() and one.converged.all()
    np.testing.assert_array_equal(res.holds, one.holds)
    np.testing.assert_allclose(res.sweep.solution.objective, one.sweep.solution.objective, rtol=1e-7)
    pt = np.asarray(res.sweep.params.path_times)
    used = (pt > trot4.t0).sum(axis=1)
    assert res.problem.path_slots == pt.shape[1] == max(slot_bucket(int(n)) for n in used)
    assert res.problem.path_slots <= one.problem.path_slots
    # a member solved in fewer slots than the widest bucket: its result is widened
    assert min(slot_bucket(int(n)) for n in used) < res.problem.path_slots
    # every bucket's program is kept per structure, whichever copy of it asks again
    again = refine_sweep(trot4.with_params(weights=W[2]), weights=W[1:2], schedule="queue")
    assert again.sweep.compile_seconds == 0.0
    nlp = res.problem.nlp
    assert np.asarray(res.sweep.solution.multipliers_ineq).shape == (3, nlp.inequality(
        np.asarray(res.sweep.solution.params)[0], res.problem.params).shape[0])
    for i in range(3):
        member = res.problem._at(member_params(res.sweep.params, res.sweep.varied, i))
        sol = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], res.sweep.solution)
        stat, feas = _stationarity(member, sol)
        assert stat <= 1e-6 and feas <= 1e-8, (i, stat, feas)


def _stationarity(problem, sol):
    """(stationarity, feasibility) of a Solution recomputed with jax.jacfwd of the NLP's
    own functions at problem's params, scaled as the solver scales them."""
    nlp, p, a = problem.nlp, problem.params, sol.params
    J0 = float(sol.cost_scale)
    grad_f = np.asarray(jax.grad(lambda x: nlp.objective(x, p))(a)) / J0
    A, b = np.asarray(nlp.linear_A), np.asarray(nlp.linear_b(p))
    Jh = np.asarray(jax.jacfwd(nlp.equality)(a, p))
    Jg = np.asarray(jax.jacfwd(nlp.inequality)(a, p))
    y, z, zl = (np.asarray(v) / J0 for v in (sol.multipliers_eq, sol.multipliers_ineq,
                                             sol.multipliers_linear))
    r_d = grad_f + Jh.T @ y + Jg.T @ z + A.T @ zl
    c = np.concatenate([np.asarray(nlp.inequality(a, p)), A @ np.asarray(a) - b])
    feas = max(np.abs(np.asarray(nlp.equality(a, p))).max(initial=0.0), c.max(), 0.0)
    return np.abs(r_d).max() / max(1.0, np.abs(grad_f).max()), feas


@pytest.mark.parametrize("formulation", ["thesis", "riding"])
def test_inequality_rows_map_into_a_layout_with_more_slots(trot4, formulation):
    """g of a layout with K path slots is g of the same problem with 2K slots at the
    mapped rows (the same path times in the first slots); the other rows are void slots',
    constant and inactive."""
    prob = trot4 if formulation == "thesis" else sitting_trot(4)
    times = np.array([0.111, 0.5, 0.87])
    q = prob.with_path_times(times)
    w = prob.with_path_slots(2 * prob.path_slots).with_path_times(times)
    assert w.path_slots == 2 * q.path_slots
    a = jnp.asarray(np.random.default_rng(5).normal(size=q.n_params) * 0.05)
    g = np.asarray(q.nlp.inequality(a, q.params))
    gw = np.asarray(w.nlp.inequality(a, w.params))
    rows = _fn.inequality_row_map(q.layout, w.layout)
    np.testing.assert_allclose(gw[rows], g, rtol=1e-12, atol=1e-12)
    rest = np.setdiff1d(np.arange(gw.size), rows)
    assert rows.size == g.size and np.unique(rows).size == rows.size
    assert rest.size == gw.size - g.size > 0 and np.all(gw[rest] < 0)
    gw2 = np.asarray(w.nlp.inequality(2 * a, w.params))
    np.testing.assert_array_equal(gw2[rest], gw[rest])                   # constant
    with pytest.raises(ValueError, match="path slots"):
        _fn.inequality_row_map(w.layout, q.layout)


def test_added_times_keep_their_distance_from_the_path_times():
    """A time added within MIN_SPACING of a path time, or of a time added before it, is
    left out (rows of one limit a few ms apart make a nearly dependent active set), unless
    none would be added: then every violating time is."""
    from jrider.problem.refine import MIN_SPACING, _spaced
    have = np.array([0.3, 0.6])
    new = np.array([0.1, 0.1 + MIN_SPACING / 2, 0.3 + MIN_SPACING / 3, 0.45, 0.6 + MIN_SPACING])
    np.testing.assert_array_equal(_spaced(new, have, MIN_SPACING), [0.1, 0.45, 0.6 + MIN_SPACING])
    near = np.array([0.3 + MIN_SPACING / 3, 0.6 - MIN_SPACING / 2])
    np.testing.assert_array_equal(_spaced(near, have, MIN_SPACING), near)
    np.testing.assert_array_equal(_spaced(np.zeros(0), have, MIN_SPACING), np.zeros(0))
