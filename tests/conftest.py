"""Fixtures several test modules share: the repository's files, the default vehicle, the
thesis example set and its design model, simulated logs, and a command-line runner."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

# the xdist workers fill the cores, as diagnose's and fit-batch's workers do: their fits
# evaluate the shooting intervals in one thread (the result is the same bit for bit)
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("DRVID_THREADS", "1")

# compiled interval blocks (driveline_id.estimate.native) cached beside pytest's own
# cache, shared by the workers, not in the user's home
os.environ.setdefault("DRVID_CACHE_DIR", str(Path(__file__).resolve().parents[1]
                                             / ".pytest_cache" / "drvid-native"))

# before any test module imports numpy: BLAS on one thread, as for the commands
import driveline_id  # noqa: E402, F401

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's top folder."""
    return ROOT


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The bundled sample logs and their truth files (``data/``)."""
    return ROOT / "data"


@pytest.fixture(scope="session")
def example_params() -> str:
    """The thesis's gear-1 example params file (``configs/thesis_example.params.yaml``)."""
    return str(ROOT / "configs" / "thesis_example.params.yaml")


@pytest.fixture(scope="module")
def vehicle():
    """The default vehicle config (scania_144l530)."""
    from driveline_id.vehicle import load_vehicle

    return load_vehicle()


@pytest.fixture(scope="module")
def example_pf(example_params):
    """The thesis example set, parsed."""
    from driveline_id.params import read_params

    return read_params(example_params)


@pytest.fixture(scope="module")
def dm(example_pf, vehicle):
    """The Model 1 design model of the thesis example set (chapters 5-6)."""
    from driveline_id.synthesis.closedloop import design_model

    pf = example_pf
    return design_model(pf.values, pf.ratios["i_t"], pf.ratios["i_f"], vehicle)


@pytest.fixture(scope="session")
def simulated_log(tmp_path_factory) -> Callable[..., tuple[str, dict]]:
    """``simulated_log(name, **spec)``: a CSV log of a drive simulated from
    :class:`~driveline_id.synthetic.DriveSpec` ``(**spec)`` and its truth document."""
    from driveline_id.synthetic import DriveSpec, synthesize, write_log

    def make(name: str, **spec) -> tuple[str, dict]:
        df, truth = synthesize(DriveSpec(**spec))
        path = tmp_path_factory.mktemp("logs") / f"{name}.csv"
        write_log(path, df)
        return str(path), truth

    return make


@pytest.fixture
def drvid():
    """``drvid(*args, cwd=None)``: run the command line in-process (click's runner),
    optionally in folder ``cwd``; exceptions other than exits propagate."""
    from click.testing import CliRunner

    from cli.main import main

    def run(*args, cwd: str | Path | None = None):
        old = os.getcwd()
        if cwd is not None:
            os.chdir(cwd)
        try:
            return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
        finally:
            os.chdir(old)

    return run
