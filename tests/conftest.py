import numpy as np
import pytest
from scipy.signal import lfilter

PROTO_B = np.array([0, 0, 0, 0.28261, 0.50666])
PROTO_A = np.array([1, -1.41833, 1.58939, -1.31608, 0.88642])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def prototype_data(rng):
    u = rng.standard_normal(200)
    y = lfilter(PROTO_B, PROTO_A, u) + 0.1 * rng.standard_normal(200)
    return u, y


def cli_here(*args):
    """A mixtune command run in this process by typer's runner, as a ``CompletedProcess`` (exit code,
    stdout, stderr): for refusals, which a new process per case would spend seconds importing for.
    An exception other than the CLI's exit is a bug and is raised with its traceback."""
    import subprocess

    from typer.testing import CliRunner

    from mixtune.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return subprocess.CompletedProcess(list(args), r.exit_code, r.stdout, r.stderr)
