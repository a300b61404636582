"""Derivatives of the rider's optimum at 50 parameters (the thesis trot at 8 pieces,
limits on the grid): da*/dθ against central differences of warm-started re-solves; the
envelope theorem dJ*/dw_i = c_i(a*); the named report. Helpers and tolerances: see
test_sensitivity.py."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_sensitivity import TRUNK, _case, _check_directions

import jrider

assert jax.config.jax_enable_x64


@pytest.fixture(scope="module")
def fifty():
    """50 parameters: the thesis trot at 8 pieces, its limits on the grid (joint A's
    torque limit is active)."""
    return _case(jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid"))


def test_derivatives_at_50_parameters_equal_central_differences(fifty):
    _check_directions(fifty, rtol=1e-4)


def test_envelope_theorem_on_the_weights(fifty):
    """J = sum_i w_i c_i(a) and no constraint depends on w: dJ*/dw_i = c_i(a*)."""
    problem, sol, p = fifty.problem, fifty.solution, fifty.problem.params
    raw = problem.cost_terms(sol.params, p.replace(weights=jnp.ones(12)))
    np.testing.assert_allclose(fifty.jac_objective[4:], raw, rtol=1e-10)
    env = jrider.objective_gradient(problem, sol)
    np.testing.assert_allclose(env.weights, raw, rtol=1e-10)


def test_sensitivity_report_names_the_body_and_the_active_limits(fifty):
    problem, sol = fifty.problem, fifty.solution
    sens = jrider.sensitivity(problem, sol)
    by_name = {(e.group, e.name): e for e in sens.parameters + sens.limits}
    env = jrider.objective_gradient(problem, sol)
    trunk = by_name[("mass", "trunk")]
    assert trunk.unit == "kg" and trunk.derivative == pytest.approx(float(env.model.mass[TRUNK]))
    assert trunk.elasticity == pytest.approx(trunk.value * trunk.derivative / sens.objective)
    # the weights' elasticities are the terms' shares of J*
    shares = sum(e.elasticity for e in sens.parameters if e.group == "weight")
    assert shares == pytest.approx(1.0, rel=1e-9)
    # joint A's torque limit holds J* up: raising it lowers J*; an inactive one is free
    assert by_name[("torque limit", "A")].derivative < 0
    assert by_name[("torque limit", "CS1")].derivative == 0
    assert sens.degeneracy["degenerate"] is False
    json.dumps(sens.to_dict(), allow_nan=False)


def test_the_commands_sensitivities_files(fifty, tmp_path):
    """What jrider trot|stop --sensitivities writes (jrider.cli.solve.write_sensitivities):
    sensitivities.json, the report of the solution, and its figure."""
    import argparse

    from jrider.cli.solve import write_sensitivities
    problem, sol = fifty.problem, fifty.solution
    said = []
    files = write_sensitivities(str(tmp_path), problem, sol, argparse.Namespace(no_figures=False), said.append)
    assert files == ["sensitivities.json", "sensitivities.png"] and said
    sens = json.loads((tmp_path / "sensitivities.json").read_text())
    assert sens["status"] == sol.status_name and sens["objective"] == pytest.approx(float(sol.objective))
    names = {(e["group"], e["name"]) for e in sens["parameters"]}
    assert ("mass", "trunk") in names and ("load", "stirrup") in names
    assert {"torque limit", "angle limit"} <= {e["group"] for e in sens["limits"]}
    assert (tmp_path / "sensitivities.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
