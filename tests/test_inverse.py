"""Inverse optimal control (jrider.fit_weights, jrider fit): bad input refused before any
solve, by the library and by the command. (The recovery of known weights is in
test_sensitivity.py, which shares the 10-parameter trot's compiled programs.)"""
from __future__ import annotations

import csv

import jax
import numpy as np
import pytest

import jrider
from jrider import Conditions
from jrider.cli import main
from jrider.inverse import Target, check_target, target_from_csv

assert jax.config.jax_enable_x64

FREE = Conditions(seat=False, stirrup="off", rein=False, gaze=False)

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
