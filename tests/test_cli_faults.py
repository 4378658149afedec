"""Faults a user meets: two runs into one folder, interrupts, unwritable folders, bad input; as real processes,
except the refusals of bad options (in this process: they touch nothing)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mixtune._files import OutputDir
from mixtune.errors import MixtuneError

from .conftest import cli_here

# a run that claims a folder, writes its result and two figures slowly, and says so
WRITER = r"""
import sys, time
from mixtune._files import OutputDir
out, tag = (None if sys.argv[1] == "-" else sys.argv[1]), sys.argv[2]
try:
    with OutputDir(out, default="out/run") as od:
        print("claimed", od.path, flush=True)
        for name in ("results.json", "fig_a.png", "fig_b.png"):
            time.sleep(0.02)
            od.write(name, tag)
except Exception as exc:
    print("refused", exc, flush=True)
    sys.exit(2)
"""


def _writer(out, tag, cwd):
    return subprocess.Popen([sys.executable, "-c", WRITER, str(out), tag], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _marker(d):
    return json.loads((d / ".mixtune-output.json").read_text())


def test_two_runs_into_one_folder_one_wins_the_other_is_refused(tmp_path):
    for i in range(20):
        d = tmp_path / f"d{i}"
        procs = [_writer(d, tag, tmp_path) for tag in ("A", "B")]
        outs = [p.communicate(timeout=60) for p in procs]
        codes = sorted(p.returncode for p in procs)
        assert codes == [0, 2], outs
        winner = "A" if procs[0].returncode == 0 else "B"
        loser_out = outs[1 if winner == "A" else 0][0]
        assert "being written by another" in loser_out or "already holds the complete results" in loser_out
        # the folder holds one run's files, all of them, and says it is complete
        assert {(d / n).read_text() for n in ("results.json", "fig_a.png", "fig_b.png")} == {winner}
        assert _marker(d)["state"] == "complete"


def test_two_runs_without_out_pick_different_folders(tmp_path):
    for i in range(20):
        cwd = tmp_path / f"c{i}"
        cwd.mkdir()
        procs = [_writer("-", tag, cwd) for tag in ("A", "B")]
        for p in procs:
            assert p.wait(timeout=60) == 0, p.stderr.read()
        dirs = sorted(p.name for p in (cwd / "out").iterdir())
        assert dirs == ["run", "run-2"]
        assert sorted((cwd / "out" / n / "results.json").read_text() for n in dirs) == ["A", "B"]


def test_an_interrupted_run_is_visibly_incomplete_and_a_rerun_replaces_it(tmp_path):
    rng = np.random.default_rng(0)
    for i in range(20):
        d = tmp_path / f"i{i}"
        p = _writer(d, "first", tmp_path)
        assert p.stdout.readline().startswith("claimed")
        time.sleep(rng.uniform(0, 0.07))
        p.send_signal(signal.SIGKILL if i % 2 else signal.SIGINT)
        p.wait(timeout=60)
        m = _marker(d)
        written = [n for n in ("results.json", "fig_a.png", "fig_b.png") if (d / n).exists()]
        if m["state"] == "complete":
            assert len(written) == 3 and not [n for n in os.listdir(d) if n.endswith(".tmp")]
        else:
            # the marker lists every file but at most the one renamed into place as the kill came
            assert m["state"] == "running" and len(set(written) - set(m["files"])) <= 1
        # a rerun into the same folder finishes it (or is refused if the first run had completed)
        r = _writer(d, "second", tmp_path)
        r.communicate(timeout=60)
        if m["state"] == "complete":
            assert r.returncode == 2 and (d / "results.json").read_text() == "first"
        else:
            assert r.returncode == 0 and _marker(d)["state"] == "complete"
            assert all((d / n).read_text() == "second" for n in ("results.json", "fig_a.png", "fig_b.png"))


def test_folders_that_are_not_ours_are_never_written(tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "fig_5_3_true_cost.png").write_text("the user's own figure")
    with pytest.raises(MixtuneError, match="files that mixtune did not write"):
        OutputDir(d).__enter__()
    assert (d / "fig_5_3_true_cost.png").read_text() == "the user's own figure"
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(MixtuneError, match="is a file"):
        OutputDir(f).__enter__()


def test_an_unwritable_folder_is_refused_before_any_work(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for out in (blocker / "x", "/proc/mixtune-cannot-write-here"):  # not creatable, even by root
        r = subprocess.run([sys.executable, "-m", "mixtune", "reproduce", "prototype", "--runs", "1", "--out", str(out)],
                           capture_output=True, text=True)
        assert r.returncode == 2 and "cannot create --out" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert "prototype runs" not in r.stdout


def mt(*args, **kw):
    return subprocess.run([sys.executable, "-m", "mixtune", *map(str, args)], capture_output=True, text=True, **kw)


def test_the_cli_ctrl_c_says_what_was_left_and_a_rerun_completes(tmp_path):
    d = tmp_path / "p"
    p = subprocess.Popen([sys.executable, "-m", "mixtune", "reproduce", "prototype", "--runs", "200", "--mc", "20",
                          "--out", str(d)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(600):  # wait until the run has claimed its folder and started working
        if (d / ".mixtune-output.json").exists():
            break
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err and "is incomplete" in err and "Traceback" not in err
    assert _marker(d)["state"] == "running" and not (d / "results.json").exists()
    r = mt("reproduce", "prototype", "--runs", "1", "--mc", "20", "--out", d)
    assert r.returncode == 0, r.stderr
    assert _marker(d)["state"] == "complete" and json.loads((d / "results.json").read_text())["settings"]["runs"] == 1
    r = mt("reproduce", "prototype", "--runs", "1", "--mc", "20", "--out", d)
    assert r.returncode == 2 and "already holds the complete results" in r.stderr


@pytest.mark.parametrize("args, message", [
    (["reproduce", "prototype", "--na", "0", "--nb", "0"], "no input parameters"),
    (["reproduce", "baselines", "--curve-budget", "0"], "--curve-budget 0 allows no query"),
    (["reproduce", "baselines", "--budget", "-5"], "--budget -5 must be >= 1"),
    (["cost", "--theta", "0.1", "--sigma2", "-1"], "--sigma2"),
])
def test_bad_options_fail_before_any_work_and_leave_no_folder(tmp_path, args, message):
    out = tmp_path / "o"
    extra = ["--out", str(out)] if args[0] == "reproduce" else []
    r = cli_here(*args, *extra)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()


def test_a_bug_keeps_its_traceback(tmp_path):
    code = ("import sys; from mixtune import cli\n"
            "def boom(*a, **k): raise KeyError('a bug')\n"
            "cli.make_plant = boom\n"
            "import mixtune.plants; mixtune.plants.make_plant = boom\n"
            "sys.argv = ['mixtune', 'cost', '--theta', '0.1']; cli.main()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" in r.stderr and "KeyError" in r.stderr


@pytest.mark.slow
def test_real_cli_runs_race_for_one_folder_20_times(tmp_path):
    """The same race through the real command (slow: two full CLI processes a round)."""
    for i in range(20):
        d = tmp_path / f"m{i}"
        procs = [subprocess.Popen([sys.executable, "-m", "mixtune", "reproduce", "moments", "--mc", "10", "--seed", str(s),
                                   "--out", str(d)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for s in (1, 2)]
        outs = [p.communicate(timeout=300) for p in procs]
        assert sorted(p.returncode for p in procs) == [0, 2], outs
        winner = 1 if procs[0].returncode == 0 else 2
        assert json.loads((d / "results.json").read_text())["settings"]["seed"] == winner
        assert _marker(d)["state"] == "complete"
        assert (d / "fig_5_1_gaussian.png").exists() and (d / "fig_5_2_chi2.png").exists()


@pytest.mark.slow
def test_real_cli_interrupted_at_random_moments_20_times(tmp_path):
    rng = np.random.default_rng(1)
    for i in range(20):
        d = tmp_path / f"r{i}"
        p = subprocess.Popen([sys.executable, "-m", "mixtune", "reproduce", "moments", "--mc", "3000", "--out", str(d)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(1200):  # from the claim of the folder on, at a random moment
            if (d / ".mixtune-output.json").exists() or p.poll() is not None:
                break
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 4.0))
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=300)
        # a Ctrl-C that lands while the interpreter shuts down, after the run has finished, meets the
        # default handler Python restores then: the process dies of SIGINT (a shell shows 130 too)
        assert p.returncode in (0, 130, -signal.SIGINT) and "Traceback" not in err, err
        state = _marker(d)["state"]
        if p.returncode == -signal.SIGINT:
            assert state == "complete", "SIGINT killed the process before its results were complete"
            continue
        assert (state == "complete") == (p.returncode == 0)
        if state != "complete":
            assert "is incomplete" in err
            r = mt("reproduce", "moments", "--mc", "20", "--out", d)
            assert r.returncode == 0, r.stderr
            assert _marker(d)["state"] == "complete" and (d / "results.json").exists()


def test_ctrl_c_while_drawing_a_figure_waits_for_the_drawing_then_interrupts(tmp_path):
    import os

    from mixtune._files import save_figure
    from mixtune.experiments.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    drawn = []
    fig.canvas.mpl_connect("draw_event", lambda event: (os.kill(os.getpid(), signal.SIGINT), drawn.append(1)))
    with pytest.raises(KeyboardInterrupt):
        save_figure(fig, tmp_path / "f.png")
    plt.close(fig)
    assert drawn  # the signal arrived during the drawing, and the drawing finished first
