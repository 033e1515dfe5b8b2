"""Particles tests: the machine FFTW wisdom directory of planner "wisdom"
(particles.planning) is a fresh directory of the test session, not the user's cache;
subprocesses inherit it."""

import os

import pytest

from particles.planning import WISDOM_ENV


@pytest.fixture(autouse=True, scope="session")
def session_wisdom_file(tmp_path_factory):
    old = os.environ.get(WISDOM_ENV)
    path = tmp_path_factory.mktemp("fftw_wisdom")
    os.environ[WISDOM_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(WISDOM_ENV, None)
    else:
        os.environ[WISDOM_ENV] = old
