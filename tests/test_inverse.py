"""Inverse optimal control (jrider.fit_weights, jrider fit): bad input refused before any
solve; recovery of known weights on the 10-parameter trot (its optimum with known
weights is the target, the fit starts from unit weights)."""
from __future__ import annotations

import csv

import jax
import numpy as np
import pytest

import jrider
from jrider import Conditions
from jrider.cli import main
from jrider.inverse import Target, check_target, target_from_csv, target_from_solution

assert jax.config.jax_enable_x64

FREE = Conditions(seat=False, stirrup="off", rein=False, gaze=False)
#: the weights the target was made with: the thesis' unit weights, four of them changed
TRUE = np.ones(12)
TRUE[[3, 4, 6, 10]] = [4.0, 0.25, 3.0, 0.5]


@pytest.fixture(scope="module")
def ten():
    return jrider.sitting_trot(formulation="thesis", limits="grid", conditions=FREE)


def test_bad_targets_are_refused_before_any_solve(ten):
    t = np.linspace(0.0, 1.2, 5)
    with pytest.raises(ValueError, match=r"shape \(5, 10\)"):
        check_target(ten, Target(t, np.zeros((5, 9))))
    bad = np.zeros((5, 10))
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite value at index \(2, 3\)"):
        check_target(ten, Target(t, bad))
    with pytest.raises(ValueError, match="1.5 s .* outside the problem's period"):
        check_target(ten, Target(np.array([0.0, 1.5]), np.zeros((2, 10))))
    init = np.ones(12)
    init[4] = 0.0
    with pytest.raises(ValueError, match="T_T12 .* must be positive"):
        jrider.fit_weights(ten, Target(t, np.zeros((5, 10))), init=init)


def _write_csv(path, times, angles_deg, drop=None):
    names = ["time_s"] + [f"theta_{j}_deg" for j in jrider.RiderModel.joint_names]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([n for n in names if n != drop])
        for t, row in zip(times, angles_deg):
            w.writerow([v for n, v in zip(names, [t, *row]) if n != drop])


def test_csv_target_and_its_errors(tmp_path):
    t = np.linspace(0.0, 1.2, 4)
    ang = np.arange(40.0).reshape(4, 10)
    _write_csv(tmp_path / "ok.csv", t, ang)
    target = target_from_csv(str(tmp_path / "ok.csv"))
    np.testing.assert_allclose(target.angles, np.radians(ang))
    _write_csv(tmp_path / "short.csv", t, ang, drop="theta_L5_deg")
    with pytest.raises(ValueError, match="missing column.*theta_L5_deg"):
        target_from_csv(str(tmp_path / "short.csv"))
    with pytest.raises(FileNotFoundError):
        target_from_csv(str(tmp_path / "none.csv"))


def test_cli_fit_refuses_bad_input_and_writes_nothing(tmp_path):
    out = tmp_path / "fit"
    assert main(["fit", str(tmp_path / "none.csv"), "--out", str(out)]) == 2
    t = np.linspace(0.0, 1.2, 4)
    _write_csv(tmp_path / "short.csv", t, np.zeros((4, 10)), drop="theta_E_deg")
    assert main(["fit", str(tmp_path / "short.csv"), "--out", str(out)]) == 2
    _write_csv(tmp_path / "late.csv", t + 1.0, np.zeros((4, 10)))
    assert main(["fit", str(tmp_path / "late.csv"), "--out", str(out), "--formulation", "thesis",
                 "--limits", "grid"]) == 2
    assert not out.exists()


@pytest.fixture(scope="module")
def recovered(ten):
    truth = jrider.solve(ten, params=ten.params.replace(weights=TRUE))
    assert truth.status_name == "CONVERGED"
    target = target_from_solution(ten, truth.params, times=np.linspace(0.0, 1.2, 37))
    start = jrider.solve(ten)
    return target, start, jrider.fit_weights(ten, target, max_steps=40)


def test_the_fit_reproduces_the_target_it_was_made_from(ten, recovered):
    target, start, fit = recovered
    angles = np.asarray(ten.evaluate(start.params, times=target.times).theta)
    before = np.degrees(np.sqrt(np.mean((angles - target.angles) ** 2)))
    assert fit.solution.status_name == "CONVERGED"
    assert fit.history[0] == pytest.approx(before, rel=1e-6)
    assert fit.rms_deg < 0.01 * before, (fit.rms_deg, before, fit.message)
    assert fit.rms_deg < 0.02
    assert all(b <= a * (1 + 1e-12) for a, b in zip(fit.history, fit.history[1:]))


def test_identifiable_weight_ratios_are_recovered(recovered):
    """Among the weights with a leverage over 0.1 deg per 10 %, the ratios are those of
    the target's weights within 10 %; a weight with no leverage is not identified."""
    _, _, fit = recovered
    strong = fit.leverage_deg > 0.1
    assert strong.sum() >= 4, fit.leverage_deg
    ratio = lambda w: np.log(w[strong] / np.exp(np.mean(np.log(w[strong]))))
    err = np.abs(ratio(fit.weights) - ratio(TRUE))
    assert np.all(err < np.log(1.1)), (err, fit.leverage_deg)
    # T_E, trebled in the target, barely moves the optimum: flagged, and not recovered
    assert not fit.identifiable[6]
