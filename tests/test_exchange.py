"""Tests of the sweep's exchange stage (jrider.sweep.exchange): donors against a loop,
the trot's members lowered only where another member's solution is lower under their
weights, re-solves equal to a sweep from the donor's solution, and bad input refused
before any solve."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

import jrider
from jrider.physics import data
from jrider.sweep import log_uniform_weights, sweep
from jrider.sweep.exchange import DEFAULT_ROUNDS, best_donors, rounds_of


def test_best_donors_equal_a_loop_over_pairs():
    rng = np.random.default_rng(3)
    B = 7
    W = rng.uniform(0.1, 10.0, size=(B, 12))
    raw = rng.uniform(1.0, 100.0, size=(B, 12))
    own = np.einsum("jk,jk->j", W, raw) * rng.uniform(0.7, 1.3, size=B)   # not all optimal
    usable = np.array([True, False, True, True, False, True, True])
    donor, predicted, better = best_donors(W, raw, own, usable)
    for j in range(B):
        costs = {k: float(W[j] @ raw[k]) for k in range(B) if usable[k]}
        k = min(costs, key=costs.get)
        assert donor[j] == k and usable[donor[j]]
        np.testing.assert_allclose(predicted[j], costs[k], rtol=1e-14)
        # a member without a usable solution of its own takes the best donor in any case
        assert better[j] == (not usable[j] or costs[k] < own[j] * (1 - 1e-6))
    assert better.any() and not better.all()
    # nobody usable: nobody gets a donor
    d, p, b = best_donors(W, raw, own, np.zeros(B, bool))
    assert (d == -1).all() and np.isinf(p).all() and not b.any()
    # one weighting for all members broadcasts
    d1, _, _ = best_donors(W[0], raw, own, usable)
    assert (d1 == d1[0]).all()


def test_best_donors_count_the_unweighted_part_of_each_objective():
    # with a smoothing term (a function of a alone) J_j(a_k) = w_j . raw_k + rest_k: a
    # member's own solution is predicted at its own objective, so an optimal member finds
    # no better donor in itself, and a donor's rest can outweigh a lower weighted sum
    rng = np.random.default_rng(4)
    B = 6
    W = rng.uniform(0.1, 10.0, size=(B, 12))
    raw = rng.uniform(1.0, 100.0, size=(B, 12))
    rest = rng.uniform(0.0, 50.0, size=B)
    own = np.einsum("jk,jk->j", W, raw) + rest
    usable = np.ones(B, bool)
    donor, predicted, better = best_donors(W, raw, own, usable, rest=rest)
    for j in range(B):
        costs = {k: float(W[j] @ raw[k] + rest[k]) for k in range(B)}
        k = min(costs, key=costs.get)
        assert donor[j] == k
        np.testing.assert_allclose(predicted[j], costs[k], rtol=1e-14)
        assert better[j] == (costs[k] < own[j] * (1 - 1e-6))
    # without the rest the same members would all look improvable by their own solution
    _, _, blind = best_donors(W, raw, own, usable)
    assert blind.all() and not better.all()


def test_rounds_of():
    assert rounds_of(False) == 0 and rounds_of(True) == DEFAULT_ROUNDS and rounds_of(2) == 2
    for bad in (-1, "yes", 1.5):
        with pytest.raises(ValueError, match="exchange must be True, False or a number of rounds"):
            rounds_of(bad)


@pytest.fixture(scope="module")
def trot8():
    return jrider.sitting_trot(formulation="thesis", n_pieces=8, limits="grid")


@pytest.mark.slow          # (on the tiny NLP: the tests below; the real trot: benchmarks/sweep.py --exchange)
def test_exchange_lowers_members_only_from_other_members_solutions(trot8):
    W = log_uniform_weights(8, low=0.1, high=10.0, seed=0)
    plain = sweep(trot8, weights=W)
    res = sweep(trot8, weights=W, exchange=True)
    assert plain.exchange is None
    ex = res.exchange
    # the first pass is the plain sweep
    np.testing.assert_allclose(ex.first_objective, plain.objective, rtol=1e-12)
    assert ex.first_status == plain.status
    moved = ex.donors >= 0
    assert moved.any(), ex                      # seed 0: member 0 reaches a higher optimum
    assert ex.tried[0] >= moved.sum() and ex.accepted.sum() == moved.sum()
    assert (res.objective <= plain.objective).all()
    assert (res.objective[moved] < plain.objective[moved] * (1 - 1e-6)).all()
    assert all(res.status[i] == "CONVERGED" for i in np.flatnonzero(moved))
    assert res.feasible().all()
    np.testing.assert_array_equal(res.solution.params[~moved], plain.solution.params[~moved])
    assert (ex.iterations[moved] > 0).all() and (ex.donor_round[moved] >= 1).all()
    assert (ex.donor_round[~moved] == 0).all()
    # a first-round donor's (first-pass) solution is lower under the member's weights
    # than the member's own optimum
    first_round = np.flatnonzero(ex.donor_round == 1)
    assert first_round.size
    for j in first_round:
        assert W[j] @ plain.raw_terms[ex.donors[j]] < plain.objective[j]
    # each moved member is what a solve from its donor's solution gives
    j = int(first_round[0])
    again = sweep(trot8, weights=W[j:j + 1], x0=plain.solution.params[ex.donors[j]])
    np.testing.assert_allclose(res.objective[j], again.objective[0], rtol=1e-10)
    # the cost terms follow the kept solutions
    np.testing.assert_allclose(res.terms.sum(axis=1), res.objective, rtol=1e-10)
    np.testing.assert_allclose((W * res.raw_terms).sum(axis=1), res.objective, rtol=1e-10)
    # the exchange stage's time is counted in the sweep's
    assert res.solve_seconds > ex.solve_seconds > 0


def test_exchange_refuses_what_it_cannot_compare_before_solving(trot8):
    W = np.ones((2, 12))
    postures = np.tile(np.deg2rad(data.POSTURE_DEG), (2, 1))
    with pytest.raises(ValueError, match="differ only in their weights .* varies postures"):
        sweep(trot8, weights=W, postures=postures, exchange=True)
    with pytest.raises(ValueError, match="varies overrides"):
        sweep(trot8, weights=W, overrides={"torque_limits": np.full((2, 10), 300.0)}, exchange=1)
    with pytest.raises(TypeError, match="exchange needs a jrider Problem"):
        sweep(trot8.nlp, weights=W, exchange=True)
    with pytest.raises(ValueError, match="number of rounds >= 0, got -2"):
        sweep(trot8, weights=W, exchange=-2)


def test_cli_exchange_writes_donors_and_refuses_negative_rounds(trot8, tmp_path, capsys, monkeypatch):
    import csv
    import json

    import jrider.sweep as js
    from jrider.cli.sweep import main
    assert main(["--n", "2", "--exchange", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert "--exchange must be >= 0 rounds, got -1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    # the CLI's own 8-piece trot has the structure of trot8: solve on trot8, whose
    # program the test above compiled, and check what the CLI passed
    passed = []

    def on_trot8(problem, **kw):
        assert problem.n_params == trot8.n_params and problem.name == trot8.name
        passed.append(kw["exchange"])
        return sweep(trot8, **kw)

    monkeypatch.setattr(js, "sweep", on_trot8)
    out = tmp_path / "run"
    # the weights of the library test above: member 0 is lowered
    assert main(["--n", "8", "--low", "0.1", "--high", "10", "--pieces", "8", "--exchange",
                 "--no-figures", "--no-cache", "--out", str(out)]) == 0
    assert passed == [3]                                  # --exchange alone: 3 rounds
    assert "the exchange lowered" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["exchange"]["n_improved"] >= 1 and s["exchange"]["rounds_run"] >= 1
    z = np.load(out / "sweep.npz")
    assert (z["objective"] <= z["first_objective"]).all()
    assert ((z["donor"] >= 0) == (z["objective"] < z["first_objective"])).all()
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["donor"]) for r in rows] == z["donor"].tolist()
    assert s["exchange"]["n_improved"] == int(np.sum(z["donor"] >= 0))


def test_exchange_rescues_members_without_a_feasible_solution_and_retries_no_pair():
    # a stand-in solver: members 0 and 2 start unusable (an INFEASIBLE verdict, a
    # violation); a re-solve lands near the donor's point, except member 2's, which stays
    # unusable. Round 2 finds only pairs (member, donor) solved already: it solves none
    from jrider.sweep.exchange import exchange

    W = np.array([[1.0, 2.0], [1.0, 1.0], [3.0, 1.0]])
    raw = np.array([[5.0, 5.0], [1.0, 1.0], [9.0, 9.0]])

    def sol_of(params, J, status, viol, its):
        return _Sol(params=np.asarray(params, float), objective=np.asarray(J, float),
                               status=np.asarray(status), max_violation=np.asarray(viol, float),
                               inner_iterations=np.asarray(its))

    sol = sol_of([[0.0], [1.0], [2.0]], (W * raw).sum(1), [2, 0, 0], [0.5, 0.0, 0.1], [10, 10, 10])
    calls = []

    def resolve(members, starts):
        calls.append((members.tolist(), starts[:, 0].tolist()))
        new_raw = raw[[1] * members.size] * 1.01      # near member 1's point, a little higher
        J = (W[members] * new_raw).sum(1)
        ok = members != 2
        return (sol_of(starts, J, np.where(ok, 0, 2), np.where(ok, 0.0, 0.3), [4] * members.size),
                W[members] * new_raw, new_raw, 0.5, 1.0)

    out, terms, raw_out, rep = exchange(W, sol, W * raw, raw.copy(), rounds=3, resolve=resolve,
                                        usable=_usable, status_names=lambda c: tuple(map(int, c)))
    assert calls == [([0, 2], [1.0, 1.0])]
    assert rep.donors.tolist() == [1, -1, -1] and rep.tried.tolist() == [2] and rep.accepted.tolist() == [1]
    np.testing.assert_allclose(out.objective, [3.03, 2.0, (W[2] * raw[2]).sum()])
    assert out.status.tolist() == [0, 0, 0] and out.max_violation[2] == 0.1   # member 2 kept its own
    np.testing.assert_array_equal(rep.first_max_violation, [0.5, 0.0, 0.1])
    assert rep.iterations.tolist() == [4, 0, 4] and rep.solve_seconds == 1.0
    np.testing.assert_allclose(raw_out[0], raw[1] * 1.01)


class _Sol(NamedTuple):                      # a pytree, as the solver's Solution
    params: np.ndarray
    objective: np.ndarray
    status: np.ndarray
    max_violation: np.ndarray
    inner_iterations: np.ndarray


def _usable(s):
    return (np.asarray(s.status) == 0) & (np.asarray(s.max_violation) <= 1e-6)


def test_exchange_tries_a_donor_again_once_its_solution_changed():
    # round 1: member 0 from member 1 fails, member 1 from member 2 improves; round 2:
    # member 1's new solution is member 0's best donor again, and this time it works
    # (member 2 takes member 1's new solution too); round 3: member 1 tries member 0's
    # new solution and ends no lower, so keeps its own
    from jrider.sweep.exchange import exchange
    W = np.array([[1.0, 1.0], [3.0, 1.0], [5.0, 1.0]])
    raw = np.array([[10.0, 10.0], [3.0, 3.0], [1.0, 6.0]])
    lands = {0: np.array([1.0, 4.5]), 1: np.array([1.0, 5.0]), 2: np.array([0.5, 7.0])}
    calls = []

    def resolve(members, starts):
        calls.append((members.tolist(), starts[:, 0].tolist()))
        new_raw = np.array([lands[j] for j in members])
        fail = [len(calls) == 1 and j == 0 for j in members]     # member 0's first try
        return (_Sol(params=np.array([[10.0 + j] for j in members]), objective=(W[members] * new_raw).sum(1),
                     status=np.where(fail, 2, 0), max_violation=np.zeros(members.size),
                     inner_iterations=np.full(members.size, 3)),
                W[members] * new_raw, new_raw, 0.0, 1.0)

    sol = _Sol(params=np.array([[0.0], [1.0], [2.0]]), objective=(W * raw).sum(1),
               status=np.zeros(3, int), max_violation=np.zeros(3), inner_iterations=np.full(3, 9))
    out, _, raw_out, rep = exchange(W, sol, W * raw, raw.copy(), rounds=3, resolve=resolve,
                                    usable=_usable, status_names=lambda c: tuple(map(int, c)))
    # starts: member 1's first solution (param 1.0), then its re-solve (param 11.0)
    # starts: member 1's first solution (param 1.0), then its re-solve (11.0), then
    # member 0's re-solve (10.0)
    assert calls == [([0, 1], [1.0, 2.0]), ([0, 2], [11.0, 11.0]), ([1], [10.0])], calls
    assert rep.donors.tolist() == [1, 2, 1] and rep.donor_round.tolist() == [2, 1, 2]
    assert rep.tried.tolist() == [2, 2, 1] and rep.accepted.tolist() == [1, 2, 0]
    np.testing.assert_allclose(out.objective, [5.5, 8.0, 9.5])
    np.testing.assert_allclose(raw_out[0], lands[0])


def test_exchange_re_solves_with_the_first_pass_schedule_and_chunk(monkeypatch):
    # the re-solves keep the first pass's chunk (slots or workers): the same compiled
    # program, not one for the number of members re-solved
    from jrider.sweep import core
    seen = []

    def fake_run_batch(problem, batched, x0, **kw):
        seen.append((sorted(batched), np.asarray(batched["weights"]).shape, x0.shape, kw["chunk"], kw["schedule"]))
        return core.BatchRun(None, None, None, 8, 1, 0.0, 0.0, kw["schedule"])

    monkeypatch.setattr(core, "run_batch", fake_run_batch)
    resolve = core._exchange_resolver("problem", {"weights": np.ones((5, 12))}, chunk=8, options=None,
                                      mesh=None, schedule="refill")
    resolve(np.array([1, 3]), np.zeros((2, 50)))
    assert seen == [(["weights"], (2, 12), (2, 50), 8, "refill")]

def test_a_re_solve_no_lower_than_rtol_is_not_kept():
    # member 0's donor predicts a lower objective; its re-solve lands back on member 0's
    # own optimum, lower only in the last digits: not an improvement, not counted
    from jrider.sweep.exchange import EXCHANGE_RTOL, exchange
    W = np.array([[1.0, 1.0], [1.0, 1.0]])
    raw = np.array([[2.0, 2.0], [1.0, 1.0]])
    sol = _Sol(params=np.array([[0.0], [1.0]]), objective=(W * raw).sum(1), status=np.zeros(2, int),
               max_violation=np.zeros(2), inner_iterations=np.full(2, 5))

    def resolve(members, starts, lower=EXCHANGE_RTOL / 10):
        J = sol.objective[members] * (1 - lower)
        return (_Sol(params=starts, objective=J, status=np.zeros(members.size, int),
                     max_violation=np.zeros(members.size), inner_iterations=np.full(members.size, 3)),
                W[members] * raw[members], raw[members], 0.0, 1.0)

    out, _, _, rep = exchange(W, sol, W * raw, raw.copy(), rounds=3, resolve=resolve, usable=_usable,
                              status_names=lambda c: tuple(map(int, c)))
    assert rep.tried.tolist() == [1] and rep.accepted.tolist() == [0] and rep.n_improved == 0
    np.testing.assert_array_equal(out.objective, sol.objective)
    # lower by more than rtol: kept
    out, _, _, rep = exchange(W, sol, W * raw, raw.copy(), rounds=1, usable=_usable,
                              resolve=lambda m, s: resolve(m, s, lower=EXCHANGE_RTOL * 10),
                              status_names=lambda c: tuple(map(int, c)))
    assert rep.accepted.tolist() == [1] and rep.donors.tolist() == [1, -1]
