"""Shared fixtures: one local Ray instance for the tests that run Ray tasks."""

from __future__ import annotations

import logging
import os

import pytest

# Read by Ray when it is imported, so set before any test module imports it: Ray's
# processes talk over loopback (by default Ray binds the machine's outward address),
# report no usage statistics and write no auth token into the home directory.
RAY_TEST_ENV = {
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_AUTH_MODE": "disabled",
}
for _key, _value in RAY_TEST_ENV.items():
    os.environ.setdefault(_key, _value)


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray instance of 2 CPUs (2 workers) for the whole session: the commands
    given ``ray=True`` use this connection instead of starting their own."""
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()
