"""Particles tests: the machine FFTW wisdom directory of planner "wisdom"
(particles.fcm.planning) and the cache of bidisperse lubrication tables (particles.near_field.lubrication)
are fresh directories of the test session, not the user's cache; subprocesses inherit them."""

import os

import pytest

from particles.near_field.lubrication import CACHE_ENV
from particles.fcm.planning import WISDOM_ENV


@pytest.fixture(autouse=True, scope="session")
def session_cache_dirs(tmp_path_factory):
    """Point each cache variable at a fresh directory for the session; restore them after."""
    names = {WISDOM_ENV: "fftw_wisdom", CACHE_ENV: "lubrication_tables"}
    old = {env: os.environ.get(env) for env in names}
    paths = {}
    for env, stem in names.items():
        paths[env] = tmp_path_factory.mktemp(stem)
        os.environ[env] = str(paths[env])
    yield paths
    for env, value in old.items():
        if value is None:
            os.environ.pop(env, None)
        else:
            os.environ[env] = value
