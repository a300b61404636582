"""Report layer without the solver: figures, stick-figure geometry, CSV/JSON, verdicts.

A hand-made Solution around a fixed design vector stands in for the solver, so these
tests are fast and do not depend on the solver's tuning."""
import csv
import json

import numpy as np
import pytest
from matplotlib.figure import Figure

import jrider
from jrider import plotting
from jrider.physics.model import JOINT_NAMES
from jrider.report import summary, verdict
from jrider.solver import KKT, Solution, Status

# The seed's own sudden-stop a* (§7.2): under jrider's model data its torques exceed
# the limits at several joints, which exercises every branch of the verdicts.
A_SEED_STOP = np.array([0.5919, 0.1174, -0.6989, -0.7377, -1.2067, 1.2939, 0.0, -0.6759,
                        -1.1745, -1.1408])


def fake_solution(problem, a, status=Status.CONVERGED, violation=0.0):
    a = np.asarray(a, float)
    z = np.zeros(0)
    return Solution(params=a, objective=np.float64(problem.objective(a)), residual=z,
                    multipliers_eq=z, multipliers_ineq=z, multipliers_linear=z,
                    max_violation=np.float64(violation), kkt=KKT(0.0, violation, 0.0),
                    active_ineq=np.zeros(0, bool), active_linear=np.zeros(0, bool),
                    cost_scale=np.float64(1.0), outer_iterations=np.int32(3),
                    inner_iterations=np.int32(30), status=np.int32(status))


@pytest.fixture(scope="module")
def stop():
    return jrider.sudden_stop(formulation="thesis", n_pieces=4, limits="grid")


def test_body_points_up_is_up_and_rider_faces_forward():
    model = jrider.default_model()
    pts = plotting.body_points(model, plotting.posture.level_base(),
                               np.deg2rad(jrider.physics.data.POSTURE_DEG))
    up = lambda n: -pts[n][1]                     # world y is down
    # Head above neck above trunk above hip above the seat; the feet below the seat.
    assert up("head_end") > up("CS1") > up("T1") > up("T12") > up("L5") > up("A") > up("M4") == 0
    assert up("C") < up("B") < 0
    # The thigh runs forward (+x) from the hip, the forearm forward to the hand.
    assert pts["B"][0] > pts["A"][0] and pts["hand_end"][0] > pts["E"][0] > pts["D"][0]
    # Correct riding posture: ear (head), shoulder, hip and heel on one vertical line.
    assert abs(pts["D"][0] - pts["A"][0]) < 0.05 and abs(pts["head_end"][0]) < 0.05
    # The saddle: a closed 50 x 10 cm rectangle hanging below M4.
    sad = pts["saddle"]
    assert sad.shape == (5, 2) and np.allclose(sad[0], sad[-1])
    assert np.isclose(np.ptp(sad[:, 0]), 0.5) and np.isclose(sad[:, 1].max(), 0.1)


def test_trajectory_figures(stop):
    figs = [plotting.plot_angles(stop, A_SEED_STOP), plotting.plot_torques(stop, A_SEED_STOP),
            plotting.plot_horse_wrench(stop, A_SEED_STOP),
            plotting.plot_posture_strip(stop, A_SEED_STOP, n=5), plotting.plot_posture()]
    assert all(isinstance(f, Figure) for f in figs)
    assert len(figs[0].axes) == 10 and len(figs[1].axes) == 10 and len(figs[2].axes) == 3
    # Each joint panel carries the trajectory, its two limits and (angles) the mean.
    assert [ax.get_ylabel() for ax in figs[0].axes[:2]] == ["θ_A [deg]", "θ_D [deg]"]
    assert len(figs[0].axes[0].get_lines()) >= 5


def test_animation_gif(stop, tmp_path):
    path = plotting.animate(stop, A_SEED_STOP, tmp_path / "a.gif", fps=5)
    data = (tmp_path / "a.gif").read_bytes()
    assert path.endswith("a.gif") and data[:6] in (b"GIF89a", b"GIF87a")
    # one frame per 1/5 s over [t0, tf], each a different pose on the same static axes
    from PIL import Image, ImageSequence
    frames = [np.asarray(f.convert("RGB"), dtype=float)
              for f in ImageSequence.Iterator(Image.open(tmp_path / "a.gif"))]
    n = int(np.floor((stop.tf - stop.t0) * 5 + 1e-9)) + 1
    assert len(frames) == n and frames[0].shape == (480, 400, 3)
    moved = np.abs(frames[0] - frames[-1]).max(axis=-1) > 16
    assert 0.001 < moved.mean() < 0.2          # the rider moved; the axes did not
    durations = [f.info["duration"] for f in ImageSequence.Iterator(Image.open(tmp_path / "a.gif"))]
    assert durations == [200] * n


def test_gif_plays_in_real_time():
    # a GIF's delays are whole centiseconds: 30 fps alternates 30 and 40 ms
    from jrider.plotting.posture import gif_durations
    d = gif_durations(37, 30.0)
    assert len(d) == 37 and set(d) == {30, 40} and all(x % 10 == 0 for x in d)
    ends = np.cumsum(d)
    assert np.all(np.abs(ends - 1000 * np.arange(1, 38) / 30.0) <= 5 + 1e-9)
    assert gif_durations(4, 5.0) == [200] * 4


def test_trajectory_csv_37_frames(stop, tmp_path):
    n = summary.write_trajectory_csv(tmp_path / "t.csv", stop, np.zeros(stop.n_params))
    rows = list(csv.reader(open(tmp_path / "t.csv")))
    assert n == 37 and len(rows) == 38
    assert rows[0] == summary.trajectory_columns() and len(rows[0]) == 51
    t = np.array([float(r[0]) for r in rows[1:]])
    assert np.allclose(t, np.arange(37) / 30.0)
    # Frame 0 is the Table A.21 posture.
    assert np.allclose([float(x) for x in rows[1][1:11]], jrider.physics.data.POSTURE_DEG, atol=1e-9)


def test_stop_verdict_names_the_joints(stop):
    sol = fake_solution(stop, A_SEED_STOP)
    f = verdict.limit_findings(stop, A_SEED_STOP)
    v = verdict.stop_verdict(stop, sol, f)
    assert v["position_held"] and not v["torques_within_limits"] and not v["stays_on"]
    assert v["joints_exceeding"] and set(v["joints_exceeding"]) <= set(JOINT_NAMES)
    for j in v["joints_exceeding"]:
        assert f"T_{j} by " in v["text"]
    assert v["text"].startswith("Verdict: the rider cannot stay on")
    # The torques it names really exceed their limits at the times given.
    report = summary.dense_report(stop, A_SEED_STOP)     # == stop.report (tested below)
    worst = {r.name.split()[0][2:]: r for r in report["torques"] if r.amount > 0}
    assert set(worst) == set(v["joints_exceeding"])
    json.dumps(v)


def test_infeasibility_paragraph_says_what_to_change(stop):
    a = np.zeros(stop.n_params)
    sol = fake_solution(stop, a, status=Status.INFEASIBLE, violation=0.5)
    v = verdict.trot_verdict(stop, sol, verdict.limit_findings(stop, a))
    assert not v["feasible"] and "no trajectory that meets every condition" in v["text"]
    assert "--pieces 8" in v["text"] and "\n" not in v["text"]
    assert "by 5.1 mm at 1.200 s it cannot be met" in v["text"]   # rider CoM condition at tf


def test_fixed_final_posture_is_diagnosed(stop):
    # The stop saddle ends level while it starts pitched 1.5 deg: with the posture fixed at
    # tf the centre-of-mass condition cannot hold there, whatever the parameters.
    a = np.zeros(stop.n_params)
    f = verdict.limit_findings(stop, a)
    (stuck,) = f["equalities"][0]["fixed_by_boundary_s"]
    assert stuck["time_s"] == pytest.approx(1.2) and stuck["amount_m"] == pytest.approx(5.1e-3, abs=1e-4)
    assert verdict.suggestions(stop, f)[0].startswith("--boundary fixed_start")


def test_dense_report_is_problem_report(stop):
    mine, theirs = summary.dense_report(stop, A_SEED_STOP), stop.report(A_SEED_STOP)
    assert mine.keys() == theirs.keys()
    for k in ("angles", "torques", "equalities"):
        for m, t in zip(mine[k], theirs[k]):
            assert m.name == t.name and m.time == t.time
            assert np.allclose(m[1:], t[1:], rtol=1e-12, atol=1e-12)


def test_evaluation_cache_holds_its_problem(stop):
    """The figures' evaluation cache is keyed on the problem's id: it holds the problem,
    so no other problem can take that id, and a problem at other params evaluates
    afresh at the same design vector."""
    import gc
    import weakref

    from jrider.plotting.trajectory import evaluations
    a = np.asarray(A_SEED_STOP)
    other = stop.with_params(weights=2.0 * np.asarray(stop.params.weights))
    ref = weakref.ref(other)
    evaluations(other, a)
    del other
    gc.collect()
    assert ref() is not None            # held by the cache
    again = evaluations(stop, a)
    assert again is evaluations(stop, a)
    assert np.allclose(again["dense"].torques, stop.evaluate(a, again["dense"].t).torques,
                       rtol=1e-12, atol=1e-12)


def test_summary_keys_and_json(stop, tmp_path):
    a = A_SEED_STOP
    sol = fake_solution(stop, a, violation=0.0)._replace(residual=np.asarray(stop.residual(a)))
    f = verdict.limit_findings(stop, a)
    s = summary.build_summary(stop, sol, case="stop", report=summary.dense_report(stop, a),
                              options={"x": 1}, timings={"total_s": 1.0},
                              verdict=verdict.stop_verdict(stop, sol, f))
    assert tuple(s) == summary.SUMMARY_KEYS
    assert len(s["cost_terms"]) == 12 and len(s["params"]) == stop.n_params
    # The terms split from the solver's residual are the problem's own.
    assert np.allclose(list(s["cost_terms"].values()), np.asarray(stop.cost_terms(a)), rtol=1e-10)
    assert np.isclose(sum(s["cost_terms"].values()), s["J"], rtol=1e-10)
    assert len(s["limits"]["angles"]) == 20 and len(s["limits"]["torques"]) == 20
    summary.write_json(tmp_path / "s.json", s)
    assert json.load(open(tmp_path / "s.json"))["problem"]["n_params"] == 10


def test_write_json_writes_non_finite_numbers_as_null(tmp_path):
    # a problem without torque limits reports a torque excess of -inf
    rec = dict(a=float("-inf"), b=[1.0, np.nan, np.float64(np.inf)], c=np.array([2.0, np.inf]),
               d={"e": np.float64(3.5), "f": (np.int64(4), None)})
    summary.write_json(tmp_path / "s.json", rec)
    assert json.load(open(tmp_path / "s.json")) == dict(a=None, b=[1.0, None, None], c=[2.0, None],
                                                      d={"e": 3.5, "f": [4, None]})


def test_riding_stop_verdict_judges_every_condition():
    """Under the riding formulation the verdict judges the stirrup in x too, and says how
    far the rein and gaze bands are passed, at the times of the 1 ms check."""
    ride = jrider.sudden_stop(n_pieces=4, limits="grid", formulation="riding")
    a = np.asarray(np.random.default_rng(4).normal(size=ride.n_params) * 0.3)
    f = verdict.limit_findings(ride, a)
    assert [e["name"] for e in f["equalities"]] == ["rider CoM x - M4 x", "foot CoM x - M4 x",
                                                    "foot CoM y - M4 y"]
    rep = ride.report(a)
    for e, r in zip(f["equalities"], rep["equalities"]):
        assert e["dense_amount_m"] == pytest.approx(r.amount, rel=1e-9, abs=1e-12)
    assert [b["name"] for b in f["bands"]] == [r.name for r in rep["bands"]]
    # summary.json's limits are the same report, with every condition
    dense = summary.dense_report(ride, a)
    assert [v.name for v in dense["equalities"]] == [v.name for v in rep["equalities"]]
    assert [v.name for v in dense["bands"]] == [v.name for v in rep["bands"]]
    np.testing.assert_allclose([v.amount for v in dense["bands"]], [v.amount for v in rep["bands"]],
                               rtol=1e-9, atol=1e-12)
    for b, r in zip(f["bands"], rep["bands"]):
        assert b["dense_amount"] == pytest.approx(r.amount, rel=1e-9, abs=1e-12)
        assert b["dense_time_s"] == pytest.approx(r.time)
    broken = [b for b in f["bands"] if b["dense_amount"] > 0]
    assert broken, "a random trajectory of this size passes a band"
    v = verdict.stop_verdict(ride, fake_solution(ride, a, Status.INFEASIBLE, 0.5), f)
    assert "Bands on the 1 ms grid" in v["text"]
    for b in broken:
        assert f"{b['meaning']} within" in v["text"] and "passed by" in v["text"]
    json.dumps(v)


def test_a_band_passed_by_a_tiny_amount_says_how_much():
    """A band passed by less than the sentence's decimals shows the amount, not 0."""
    bands = [{"dense_amount": 2e-9, "half_width": 0.1745, "unit": "rad", "meaning": "the head",
              "dense_time_s": 0.6},
             {"dense_amount": 0.002, "half_width": 0.0075, "unit": "m", "meaning": "the wrist",
              "dense_time_s": 0.1},
             {"dense_amount": -1e-3, "half_width": 0.0075, "unit": "m", "meaning": "the bit",
              "dense_time_s": 0.1}]
    text = verdict._band_sentence({"bands": bands})
    assert "the head within 10.00 deg: passed by 1.1e-07 deg at 0.600 s" in text
    assert "the wrist within 7.5 mm: passed by 2.0 mm at 0.100 s" in text
    assert "the bit within 7.5 mm: held" in text and "passed by 0.00" not in text
