"""Plan libraries (ddp_runtime/plan_library.py): the file, the lookup, the restart's plan from it,
and the benchmark entry's shipped libraries (ddp_runtime/realaigym/library.py)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.plan_library import (FORMAT, LibraryError, LibraryLookup, PlanLibrary, fingerprint, library_file,
                                      load_library, save_library)

ANGLES = np.array([True, True, False, False])


def _entry(robot="pendubot", **kw):
    """The realtime preset's entry without a library (synchronous), and its MPC after restart()."""
    from ddp_runtime.realaigym import library as L
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    f = with_overrides(L.builder_factory(load_preset("realtime", robot)), **kw)
    c = f()
    c.rhc.restart()
    return f, c


def _one_entry_library(c, x0: np.ndarray, seeds: int = 0, neighbours: int = 1) -> PlanLibrary:
    plan = c.rhc.best_start(x0, seeds=seeds)
    return PlanLibrary(x0[None, :], plan.U[None], dict(fingerprint=fingerprint(c.rhc.problem), neighbours=neighbours,
                                                      scale=[1.0, 1.0, 0.1, 0.1]))


def test_nearest_wraps_the_angles_and_gives_whole_turn_offsets():
    """The distance wraps the angles into [-pi, pi) and scales the states: x just across the
    +-pi seam from an entry is nearest to it, its offset x's whole turns less the entry's."""
    S = np.array([[math.pi - 0.05, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 30.0, 0.0]])
    lib = PlanLibrary(S, np.zeros((3, 5, 1)), dict(scale=[1.0, 1.0, 0.1, 0.1], neighbours=2))
    x = np.array([-math.pi + 0.05 + 4 * math.pi, 0.0, 0.0, 0.0])  # 3 pi + 0.05: 0.1 rad and a turn from entry 0
    idx, off = lib.nearest(x, ANGLES)
    assert list(idx) == [0, 1]
    np.testing.assert_allclose(off[0], [2 * math.pi, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(off[1], [4 * math.pi, 0, 0, 0], atol=1e-12)  # 3 pi + 0.05 from 0: -pi + 0.05 wrapped
    # the velocities count by the scale: 30 rad/s = 3 rad; entry 2 is nearest to a fast state
    assert lib.nearest(np.array([1.0, 0.0, 29.0, 0.0]), ANGLES, k=1)[0][0] == 2


def test_save_load_round_trip_and_one_line_errors(tmp_path):
    lib = PlanLibrary(np.ones((2, 4)), np.full((2, 3, 1), 0.25), dict(neighbours=2, scale=[1, 1, 0.1, 0.1], note="x"))
    path = save_library(tmp_path / "lib.npz", lib)
    back = load_library(path)
    np.testing.assert_array_equal(back.states, lib.states)
    np.testing.assert_array_equal(back.controls, lib.controls)  # 0.25 is exact in float32
    assert back.meta["note"] == "x" and back.meta["format"] == FORMAT
    assert library_file(path) is library_file(path)  # read once while unchanged
    with pytest.raises(LibraryError, match="nope.npz: no such plan library"):
        load_library(tmp_path / "nope.npz")
    (tmp_path / "bad.npz").write_text("not a library")
    with pytest.raises(LibraryError, match="bad.npz: not a plan library"):
        load_library(tmp_path / "bad.npz")
    for bad, what in ((dict(neighbours=0), "neighbours"), (dict(scale=[1, 1]), "scale")):
        with pytest.raises(LibraryError, match=what):
            PlanLibrary(np.ones((2, 4)), np.zeros((2, 3, 1)), bad)
    with pytest.raises(LibraryError, match="finite"):
        PlanLibrary(np.full((1, 4), np.nan), np.zeros((1, 3, 1)))


def test_a_library_of_another_problem_is_refused():
    """check(): the fingerprint names what differs (here the torque weight R)."""
    f, c = _entry()
    x0 = np.array([2.8, -1.0, -7.0, -2.7])
    lib = _one_entry_library(c, x0)
    lib.check(c.rhc.problem)
    other = replace(c.rhc.problem, weights=replace(c.rhc.problem.weights, R=c.rhc.problem.weights.R * 2))
    with pytest.raises(LibraryError, match=r"built for another problem \(R: "):
        lib.check(other)


def test_lookup_replays_an_entry_exactly_and_shifts_whole_turns():
    """The lookup's plan of an entry, rolled out through its gains from the entry's own state, is
    the entry's plan (the same dynamics: exact); from the state two turns on, the same plan two
    turns on; its gains are the backward sweep's at the plan (nonzero)."""
    f, c = _entry()
    x0 = np.array([2.8, -1.0, -7.0, -2.7])
    lib = _one_entry_library(c, x0)
    s = c.rhc.solver
    lk = LibraryLookup(lib, s)
    assert np.abs(lk.K[0]).max() > 0
    np.testing.assert_allclose(lk.C[0], lib.controls[0], rtol=0, atol=1e-12)
    for turns in (0, 2):
        x = x0 + np.array([2 * math.pi * turns, 0, 0, 0])
        ((i, X, C, K),) = list(lk.candidates(x))
        roll = s.rollout(x, X, C, np.zeros_like(C), K, 0.0)
        np.testing.assert_allclose(roll.X, lk.X[0] + np.array([2 * math.pi * turns, 0, 0, 0]), rtol=0, atol=1e-9)
        np.testing.assert_allclose(roll.U, lib.controls[0], rtol=0, atol=1e-9)


def test_restart_takes_the_library_plan_and_refines_it_as_the_first_candidate():
    """With a library, the cold solve after restart() is the library's plan (0 iterations, no
    solve), ``library_plans`` counts it, and the restart's candidates start with DDP from it, then
    DDP from zeros; the first candidate's plan costs no more than the library's rollout."""
    from ddp_runtime.mpc import RecedingHorizonController
    f, c = _entry()
    x0 = np.array([2.8, -1.0, -7.0, -2.7])
    lib = _one_entry_library(c, x0)
    m = RecedingHorizonController(c.problem, c.sopt, c.mopt, seed_problem=c.seed_problem, goal_set=c.rhc.goal_set,
                                  library=lib)
    assert m.library is lib
    m.restart()
    x = x0 + np.array([0.01, -0.01, 0.05, 0.0])
    plan = m.control(x)[1]
    assert plan.iterations == 0 and m.library_plans == 1
    # control() solved the first candidate (DDP from the library's rollout) and offered it
    assert m._candidates[:1] == ["ddp"] and len(m._candidates) == c.mopt.restart_candidates - 1  # one entry: "library 0"
    # by iLQR (the preset's ilqr_candidates) the multistart's "ilqr" start would repeat "ddp": left out
    assert c.mopt.ilqr_candidates and c.mopt.restart_multistart and "ilqr" not in m._candidates
    full = RecedingHorizonController(c.problem, c.sopt, replace(c.mopt, ilqr_candidates=False),
                                     seed_problem=c.seed_problem, goal_set=c.rhc.goal_set, library=lib)
    full.restart()
    full.control(x)
    assert full._candidates[:2] == ["ddp", "ilqr"]
    cand = m.candidate_plan
    assert cand is not None and cand.iterations >= 1 and cand.cost <= plan.cost
    m.reset()  # a new run: the first cold solve is the multistart (no library), the count starts over
    assert m.control(x)[1].iterations > 0 and m.library_plans == 0
    with pytest.raises(ValueError, match="either"):
        RecedingHorizonController(c.problem, c.sopt, replace(c.mopt, plan_library="x.npz"), library=lib)
    with pytest.raises(TypeError, match="PlanLibrary"):
        RecedingHorizonController(c.problem, c.sopt, c.mopt, library="x.npz")


def test_best_start_ranks_above_ddp_from_zeros():
    """best_start: the best of the starts by the candidate rank (goal_time here): it has at least
    as many knots above the benchmark's line as DDP from zeros alone, and is no dearer on a tie."""
    f, c = _entry()
    m = c.rhc
    x0 = np.array([2.05, -2.14, -5.9, 27.3])
    best = m.best_start(x0, seeds=2)
    plain = m._start("ddp", x0, solver=m._candidate_solver())[0][0]
    nb, npl = int(m.goal_set(best.X).sum()), int(m.goal_set(plain.X).sum())
    assert nb > npl or (nb == npl and best.cost <= plain.cost)


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_the_shipped_libraries_fit_the_realtime_presets_and_rebuild(robot):
    """The realtime preset's plan_library (ddp_runtime/realaigym/libraries/) loads for its problem
    (the entry builds), and rebuilding two of its entries from their states (library.build_entry)
    gives the stored controls to float32's precision: the shipped file is what the code builds."""
    from ddp_runtime.realaigym import library as L
    from ddp_runtime.realaigym.ddp_controller import library_path
    from ddp_runtime.realaigym.presets import load_preset
    f = load_preset("realtime", robot)
    assert f.plan_library == f"libraries/realtime_{robot}.npz"
    lib = library_file(library_path(f.plan_library))
    assert lib.n >= 1000 and lib.meta["robot"] == robot
    c = f()
    assert c.rhc.library is lib
    g = L.builder_factory(f)
    for i in (0, lib.n - 1):
        U = np.array(L.build_entry(L.EntrySpec(g, i, tuple(lib.states[i]))))
        np.testing.assert_allclose(U, lib.controls[i], rtol=0, atol=6.0 * 2 ** -23)


def test_an_entry_does_not_depend_on_what_its_process_built_before(monkeypatch):
    """build_entry from a fresh MPC each time: a state's random starts are seeded alike (and its
    controls are the same) whether it is the process's first entry or comes after another; before
    the fix their seed followed the process's restart count."""
    from ddp_runtime import mpc
    from ddp_runtime.realaigym import library as L
    from ddp_runtime.realaigym.presets import load_preset
    seeded = []
    real = mpc.named_seed
    monkeypatch.setattr(mpc, "named_seed", lambda p, x, restart, name: seeded.append((restart, name)) or
                        real(p, x, restart, name))
    g = replace(L.builder_factory(load_preset("realtime", "pendubot")), restart_candidates=6)
    x, other = (2.05, -2.14, -5.9, 27.3), (3.1, -1.05, -2.1, -4.0)
    first = L.build_entry(L.EntrySpec(g, 0, x))
    first_seeds, seeded[:] = list(seeded), []
    L.build_entry(L.EntrySpec(g, 1, other))
    seeded.clear()
    assert L.build_entry(L.EntrySpec(g, 2, x)) == first
    assert seeded == first_seeds and ("random 0" in {n for _, n in seeded})


def test_reset_states_are_seeded_and_inside_the_limits():
    from ddp_runtime.realaigym.library import reset_states
    a, b = reset_states("pendubot", 20, seed=3), reset_states("pendubot", 20, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, reset_states("pendubot", 20, seed=4))
    assert np.isfinite(a).all() and np.abs(a[:, 2:]).max() < 40
    with pytest.raises(ValueError, match="integer >= 1"):
        reset_states("pendubot", 0)


def test_realaigym_library_command_builds_a_file_the_entry_takes(tmp_path, capsys):
    """realaigym library --states 2: a library file the entry loads (--plan-library / the preset
    key); --states with another benchmark is a one-line error."""
    from ddp_runtime.cli import main
    from ddp_runtime.realaigym.presets import load_preset, with_overrides
    assert main(["realaigym", "library", "--robot", "pendubot", "--preset", "realtime", "--states", "2",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    path = tmp_path / "realtime_pendubot.npz"
    lib = load_library(path)
    assert lib.n == 2 and lib.meta["states"] == 2 and lib.meta["preset"] == "realtime"
    c = with_overrides(load_preset("realtime", "pendubot"), plan_library=str(path))()
    assert c.rhc.library.n == 2
    assert main(["realaigym", "global", "--robot", "pendubot", "--states", "3", "--out", str(tmp_path / "g")]) == 2
    assert "--states: only with library" in capsys.readouterr().err


def test_a_missing_or_foreign_library_is_a_one_line_error(tmp_path, capsys):
    """--plan-library of a missing file (realaigym) and a library of another problem (swingup: the
    default pendubot problem, not the entry's) end the command with one line naming the problem."""
    from ddp_runtime.cli import main
    from ddp_runtime.realaigym.ddp_controller import library_path
    assert main(["realaigym", "global", "--robot", "pendubot", "--preset", "realtime", "--plan-library",
                 str(tmp_path / "nope.npz"), "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("nope.npz: no such plan library") and "\n" not in err
    shipped = str(library_path("libraries/realtime_pendubot.npz"))
    assert main(["swingup", "--robot", "pendubot", "--duration", "0.05", "--plan-library", shipped,
                 "--no-figures", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "was built for another problem (model: " in err and "\n" not in err
