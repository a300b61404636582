"""The jrider command line, run in-process (jrider.cli.main) on cheap settings.

The two case runs are honest solves with a small iteration cap: their status may be
anything; what is tested is that every outcome is written and explained completely."""
import csv
import json
import os
import subprocess
import sys

import pytest

import jrider
import jrider.cli.solve
from jrider.cli import main
from jrider.physics.model import JOINT_NAMES
from jrider.report.summary import SUMMARY_KEYS, trajectory_columns

CHEAP = ["--pieces", "4", "--max-outer", "2", "--quiet"]
FIGURES = ("angles.png", "torques.png", "horse_wrench.png", "posture_strip.png", "saddle.png")


# the command turns on JAX's persistent compilation cache for the whole process
pytestmark = pytest.mark.usefixtures("persistent_cache_left_as_found")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    # the command keeps compiled programs on disk by default: here, in the test's folder
    mp = pytest.MonkeyPatch()
    mp.setenv("JRIDER_CACHE_DIR", str(root / "xla"))
    out = {"cache": root / "xla"}
    # the trot on the default limits (every instant, refined), the stop on the thesis' grid
    for case, extra in (("trot", ["--no-animation"]), ("stop", ["--limits", "grid", "--no-animation"])):
        folder = root / case
        rc = main([case, *CHEAP, *extra, "--out", str(folder)])
        out[case] = (rc, folder)
    mp.undo()
    return out


def test_compiled_programs_are_cached(runs):
    assert any(runs["cache"].iterdir()), "the solver's compiled program was not cached"


def test_unusable_cache_folder_is_a_clear_error(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("JRIDER_CACHE_DIR", str(blocker))
    out = tmp_path / "o"
    assert main(["trot", *CHEAP, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(blocker) in err and "--no-cache" in err and not out.exists()


def _png(path):
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("case", ["trot", "stop"])
def test_case_writes_every_file(runs, case):
    rc, folder = runs[case]
    assert rc in (0, 1)                                    # feasible or not: both reported
    s = json.loads((folder / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(s)
    expected = {"summary.json", "trajectory.csv", *FIGURES}
    assert expected <= set(os.listdir(folder)) and set(s["files"]) == set(os.listdir(folder))
    for f in FIGURES:
        assert _png(folder / f), f
    # No temporary folder is left beside the results.
    assert [p for p in os.listdir(folder.parent) if "partial" in p] == []
    # summary.json: the documented content.
    assert s["case"] == case and s["jrider_version"] == jrider.__version__
    assert s["problem"]["n_pieces"] == 4 and s["options"]["max_outer"] == 2
    bounds = "hull" if case == "trot" else "grid"
    assert s["problem"]["angle_bounds"] == s["options"]["angle_bounds"] == bounds
    assert s["options"]["limits"] == ("every_instant" if case == "trot" else "grid")
    # the default formulation, riding: every condition listed and imposed, the smoothing term
    assert s["options"]["formulation"] == s["problem"]["formulation"] == "riding"
    cond = s["problem"]["conditions"]
    assert {"seat", "stirrup", "rein", "gaze"} <= set(cond)
    assert all(cond[k]["imposed"] for k in ("seat", "stirrup", "rein", "gaze"))
    assert cond["stirrup"]["form"] == "vector"
    assert [b["name"] for b in s["limits"]["bands"]] == ["wrist-to-bit distance - rein length",
                                                         "head pitch - gaze pitch"]
    assert s["problem"]["smoothing"] == pytest.approx(1e-4)
    assert set(s["cost_terms"]) == {*jrider.problem.TERM_NAMES, "smoothing"}
    assert s["J"] == pytest.approx(sum(s["cost_terms"].values()), rel=1e-12)
    ref = s["refinement"]
    # the stop on the thesis' knots at 4 pieces: 12 position rows on 10 parameters
    assert s["problem"]["overdetermined"] == (s["problem"]["n_equality"] > s["problem"]["n_params"])
    assert s["problem"]["overdetermined"] == (case == "stop")
    if case == "stop":
        assert ref is None
    else:
        assert ref["rounds"] and ref["tolerances"]["position_m"] == 0.5e-3
        assert ref["holds"] == (s["limits"]["max_torque_violation_Nm"] <= 0.1
                                and s["limits"]["max_equality_violation_m"] <= 0.5e-3
                                and s["limits"]["max_angle_violation_deg"] <= 0.01)
        assert len(ref["path_times_s"]) == ref["rounds"][-1]["path_times"]
    assert s["problem"]["hull_subdivisions"] == s["options"]["hull_subdivisions"] == 1
    assert s["solver"]["status"] in ("CONVERGED", "INFEASIBLE", "MAX_ITERATIONS", "NON_FINITE")
    assert len(s["params"]) == s["problem"]["n_params"]
    assert {"angles", "torques", "equalities"} <= set(s["limits"])
    assert all({"name", "amount_Nm", "time_s"} <= set(v) for v in s["limits"]["torques"])
    for k in ("first_solve_s", "compile_s", "solve_s", "total_s"):
        assert s["timings"][k] >= 0
    assert isinstance(s["verdict"]["text"], str) and len(s["verdict"]["text"]) > 40
    # trajectory.csv: 37 frames of 1.2 s at 30 fps, plus the header.
    rows = list(csv.reader(open(folder / "trajectory.csv")))
    assert rows[0] == trajectory_columns() and len(rows) == 38
    assert all(len(r) == len(rows[0]) for r in rows)
    assert float(rows[-1][0]) == pytest.approx(1.2)


def test_stop_verdict_names_joints(runs):
    _, folder = runs["stop"]
    v = json.loads((folder / "summary.json").read_text())["verdict"]
    assert {"stays_on", "position_held", "torques_within_limits", "joints_exceeding"} <= set(v)
    assert v["text"].startswith("Verdict: the rider ")
    assert v["joints_exceeding"], "the seed's stop exceeds torque limits; so does jrider's"
    for j in v["joints_exceeding"]:
        assert j in JOINT_NAMES and f"T_{j}" in v["text"]


def test_refuses_to_overwrite(runs, capsys):
    _, folder = runs["trot"]
    before = sorted(os.listdir(folder))
    capsys.readouterr()
    assert main(["trot", *CHEAP, "--out", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jrider: error:") and "--force" in err[0]
    assert sorted(os.listdir(folder)) == before


def _write(path, text):
    path.write_text(text)
    return str(path)


BAD = {
    "unknown option": lambda d: ["trot", "--no-such-option"],
    "unknown subcommand": lambda d: ["gallop"],
    "weights file of the wrong length": lambda d: ["trot", "--weights", _write(d / "w.txt", "1 2 3\n")],
    "weights json of the wrong length": lambda d: ["trot", "--weights", _write(d / "w.json", "[1, 2]")],
    "weights list of the wrong length": lambda d: ["stop", "--weights", "1,2,3"],
    "negative weight": lambda d: ["stop", "--weights", ",".join(["1"] * 11 + ["-1"])],
    "missing weights file": lambda d: ["trot", "--weights", str(d / "nope.json")],
    "posture outside the limits": lambda d: ["trot", "--posture-deg", "51,69,-110,0,0,70,-35,0,0,95"],
    "posture of the wrong length": lambda d: ["trot", "--posture-deg", "51,69"],
    "unreadable marker file": lambda d: ["trot", "--markers", _write(d / "m.csv", "time,M1_x\n0,zz\n")],
    "missing marker file": lambda d: ["stop", "--markers", str(d / "none.csv")],
    "marker file of another type": lambda d: ["trot", "--markers", _write(d / "m.txt", "x")],
    "bad pieces": lambda d: ["trot", "--pieces", "0"],
    "bad continuity": lambda d: ["trot", "--degree", "3", "--continuity", "3"],
    "bad grid": lambda d: ["trot", "--grid", "everywhere"],
    "unknown angle bounds": lambda d: ["trot", "--angle-bounds", "always"],
    "no hull subdivisions": lambda d: ["stop", "--angle-bounds", "hull", "--hull-subdivisions", "0"],
    "coarse start without finer pieces": lambda d: ["trot", "--pieces", "4", "--start", "coarse"],
    "unknown start": lambda d: ["trot", "--start", "random"],
    "unknown limits": lambda d: ["trot", "--limits", "somewhere"],
    "zero angle tolerance": lambda d: ["trot", "--angle-tol-deg", "0"],
    "negative torque tolerance": lambda d: ["stop", "--torque-tol", "-1"],
    "NaN position tolerance": lambda d: ["trot", "--position-tol-mm", "nan"],
    "no refinement rounds": lambda d: ["trot", "--max-rounds", "0"],
    "unknown formulation": lambda d: ["trot", "--formulation", "comfort"],
    "unknown stirrup condition": lambda d: ["trot", "--stirrup", "both"],
    "zero rein band": lambda d: ["trot", "--rein-band-mm", "0"],
    "negative gaze band": lambda d: ["stop", "--gaze-band-deg", "-5"],
    "a bit the arm cannot reach": lambda d: ["trot", "--formulation", "riding", "--bit-m", "3,0"],
    "a bit of one number": lambda d: ["trot", "--bit-m", "0.9"],
    "more equality constraints than parameters": lambda d: [
        "trot", "--formulation", "thesis", "--limits", "grid", "--grid", "quadrature",
        "--boundary", "periodic", "--pieces", "8"],
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_one_line_exit_2_nothing_written(name, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = BAD[name](tmp_path)
    out = tmp_path / "out"
    before = set(os.listdir(tmp_path))
    capsys.readouterr()
    assert main([*args, "--out", str(out)] if args[0] in ("trot", "stop") else args) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jrider: error: "), cap.err
    assert cap.out == ""
    assert set(os.listdir(tmp_path)) == before          # no results/ and no out/


def test_gpu_without_gpu_is_a_clear_error(capsys, tmp_path):
    import jax
    try:
        has_gpu = bool(jax.devices("gpu"))
    except RuntimeError:
        has_gpu = False
    if has_gpu:
        pytest.skip("a GPU is present")
    capsys.readouterr()
    assert main(["trot", "--gpu", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "GPU" in err[0] and not (tmp_path / "o").exists()


def test_starts_without_multistart(capsys, tmp_path, monkeypatch):
    # Simulates a jrider without the sweep engine's multistart.
    monkeypatch.setattr(jrider.cli.solve, "_multistart", lambda: None)
    assert main(["trot", "--starts", "4", "--out", str(tmp_path / "o")]) == 2
    assert "multistart" in capsys.readouterr().err


def test_help_of_the_module_and_subcommands(capsys):
    r = subprocess.run([sys.executable, "-m", "jrider", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "trot" in r.stdout and "stop" in r.stdout
    for case in ("trot", "stop"):
        assert main([case, "--help"]) == 0
        text = capsys.readouterr().out
        for opt in ("--weights", "--pieces", "--degree", "--grid", "--posture-deg", "--saddle",
                    "--markers", "--no-loads", "--gpu", "--cpu", "--starts", "--max-outer",
                    "--quiet", "--out", "--force", "--no-animation", "--sensitivities"):
            assert opt in text, (case, opt)


def test_start_auto_is_coarse_for_the_trot_from_12_pieces():
    import jrider.problem.start
    from jrider.cli import build_parser
    from jrider.cli.solve import COARSE_FROM, COARSE_PIECES, start_kind
    assert COARSE_PIECES == jrider.problem.start.COARSE_PIECES
    kind = lambda *a: start_kind(build_parser().parse_args(list(a)))
    assert kind("trot") == "zero"                                  # riding: 4 pieces
    assert kind("trot", "--formulation", "thesis") == "zero"       # 6 pieces
    assert kind("trot", "--limits", "grid") == "zero"              # 8 pieces
    assert kind("trot", "--pieces", str(COARSE_FROM)) == "coarse"
    assert kind("stop", "--pieces", str(COARSE_FROM)) == "zero"
    assert kind("trot", "--pieces", "16", "--starts", "4") == "coarse"   # one of the 4 starts
    assert kind("trot", "--formulation", "thesis", "--start", "coarse") == "coarse"
    with pytest.raises(ValueError, match="needs --pieces > 4"):
        kind("trot", "--start", "coarse")                          # 4 pieces: nothing coarser
    assert kind("trot", "--pieces", "16", "--start", "zero") == "zero"


def test_fast_cpu_compile_flag_leaves_the_users_choice_and_a_running_backend(monkeypatch):
    from jrider import _config
    flag = _config.FAST_CPU_COMPILE_FLAG
    # the suite compiles as the command does (tests/conftest.py), where this jaxlib has the flag
    low, high = _config._FAST_CPU_COMPILE_JAXLIB
    assert (flag in os.environ.get("XLA_FLAGS", "").split()) == (low <= _config._jaxlib_version() < high)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert not _config.use_fast_cpu_compile()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    monkeypatch.setenv("XLA_FLAGS", f"--xla_dump_to=/nowhere {flag}")
    assert _config.use_fast_cpu_compile()
    # XLA has read its flags once this process computed: too late to add it
    import jax.numpy as jnp
    jnp.ones(1).block_until_ready()
    monkeypatch.setenv("XLA_FLAGS", "")
    assert not _config.use_fast_cpu_compile() and os.environ["XLA_FLAGS"] == ""
    # a jaxlib not known to have the flag: never added (XLA stops at a flag it does not know)
    monkeypatch.setattr(_config, "_jaxlib_version", lambda: (0, 5))
    assert not _config.use_fast_cpu_compile() and os.environ["XLA_FLAGS"] == ""
