import json
import subprocess
import sys

import numpy as np
import pytest


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mixtune", *args], capture_output=True, text=True, cwd=cwd)


def test_version_and_help():
    r = run("--version")
    assert r.returncode == 0 and "mixtune 0.3.1" in r.stdout
    r = run("identify", "--help")
    assert r.returncode == 0 and "--kernel" in r.stdout


def test_help_texts_keep_the_config_sections_they_name():
    # rich reads "[plant]" as a markup tag and drops it unless it is escaped
    from typer.testing import CliRunner

    from mixtune.cli import app

    runner = CliRunner()
    for args, section in ((["study", "--help"], "[plant]"), (["run", "--help"], "[plant] section"),
                          (["reproduce", "rig", "--help"], "[model] n_mc")):
        r = runner.invoke(app, args, terminal_width=200)
        assert r.exit_code == 0 and section in r.output, (args, r.output)


def test_identify_bundled_data_writes_model_json(tmp_path):
    out = tmp_path / "m.json"
    r = run("identify", "--model", "arx", "--na", "4", "--nb", "2", "--nk", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["model"] == "arx" and d["kernel"] == "tc"
    assert len(d["impulse_response"]) == 100 and d["impulse_response"][:3] == [0.0, 0.0, 0.0]
    assert set(d["hyperparameters"]) == {"a_lambda", "a_beta", "b_lambda", "b_beta"}
    # refuses to overwrite recorded output
    r = run("identify", "--out", str(out))
    assert r.returncode != 0 and "already exists" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("model", ["fir", "oe", "armax", "bj"])
def test_identify_each_structure(tmp_path, model, rng):
    from scipy.signal import lfilter

    u = rng.standard_normal(300)
    y = lfilter([0, 0.5, 0.3], [1, -1.2, 0.5], u) + 0.05 * rng.standard_normal(300)
    data = tmp_path / "d.csv"
    np.savetxt(data, np.column_stack([u, y]), delimiter=",", header="u,y", comments="")
    out = tmp_path / "m.json"
    r = run("identify", str(data), "--model", model, "--out", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["log_marginal_likelihood"] is None or model == "fir"
    ir = np.array(d["impulse_response"])
    true = lfilter([0, 0.5, 0.3], [1, -1.2, 0.5], np.eye(1, 100)[0])
    assert np.linalg.norm(ir - true) / np.linalg.norm(true) < 0.1


@pytest.mark.parametrize(
    "content, args, match",
    [
        ("u,y\n1,2\n1,nan\n" * 1, [], "NaN/inf"),
        ("u,z\n1,2\n", [], "no column 'y'"),
        ("u,y\n", [], "no data rows"),
        ("u,y\n1,x\n", [], "not a number"),
        ("u,y\n" + "1,2\n" * 10, ["--model", "arx", "--na", "20", "--nb", "20", "--kernel", "none"], "lower the orders"),
        ("u,y\n1,2\n", ["--model", "narx"], "narx"),
        ("u,y\n1,2\n", ["--kernel", "rbf"], "rbf"),
    ],
)
def test_identify_bad_input_exits_nonzero_without_traceback(tmp_path, content, args, match):
    data = tmp_path / "d.csv"
    data.write_text(content)
    r = run("identify", str(data), "--out", str(tmp_path / "m.json"), *args)
    assert r.returncode != 0
    assert match in r.stderr + r.stdout
    assert "Traceback" not in r.stderr
