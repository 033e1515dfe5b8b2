"""Particles tests: the machine FFTW wisdom directory of planner "wisdom"
(particles.planning) and the cache of bidisperse lubrication tables (particles.lubrication)
are fresh directories of the test session, not the user's cache; subprocesses inherit them."""

import os

import pytest

from particles.lubrication import CACHE_ENV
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


@pytest.fixture(autouse=True, scope="session")
def session_lubrication_cache(tmp_path_factory):
    old = os.environ.get(CACHE_ENV)
    path = tmp_path_factory.mktemp("lubrication_tables")
    os.environ[CACHE_ENV] = str(path)
    yield path
    if old is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = old
