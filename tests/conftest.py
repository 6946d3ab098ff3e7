"""Shared fixtures: the project's FMUs built once per test session."""

import sys

import pytest
from c_controller_support import checked_fmus, slave_factory, unzip_fmus

from gacpp.cosim.hosting import install_logger_proxy
from gacpp.fmu.registry import build_all


@pytest.fixture(scope="session")
def project_fmus(tmp_path_factory):
    """Build the three project FMUs (with reference files) into a temporary folder."""
    out = tmp_path_factory.mktemp("build")
    paths = build_all(out)
    return {"dir": out, **paths}


@pytest.fixture(autouse=True)
def _keep_sys_path():
    """Every FMU instance puts its resources/ first on sys.path; restore it after each test."""
    saved = list(sys.path)
    yield
    sys.path[:] = saved


@pytest.fixture(autouse=True)
def _restore_fmpy_logger_proxy():
    """fmpy 0.3.32's native logger proxy forwards every proxied callback to the one registered
    last; a test that registers its own and lets it be freed would make the next message of any
    instance call freed memory. Point it back to the project's dispatcher
    (gacpp.cosim.hosting.fmi2_callbacks), which lives as long as the process, after each test."""
    yield
    install_logger_proxy()


@pytest.fixture(scope="session")
def session_fmus(project_fmus):
    """The session's FMUs, checked to hold the three C FMUs."""
    return checked_fmus(project_fmus)


@pytest.fixture(scope="session")
def unzipped_fmus(session_fmus, tmp_path_factory):
    """The C and Python controller FMUs, the C pattern and the C ideal plant, each unzipped once."""
    return unzip_fmus(session_fmus, tmp_path_factory)


@pytest.fixture
def make_slave(unzipped_fmus):
    """``make_slave(model="GacppControllerC", name="s", **kw)``: a fmpy-hosted instance, freed after the test."""
    yield from slave_factory(unzipped_fmus)
