"""Fixtures of the tests with the real ``ros2`` command line (see cli.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from ros2tools.cli import Ros2, Unavailable, in_ci, install, shared_dir, sourced_environment


@pytest.fixture(scope="session")
def ros2(tmp_path_factory: pytest.TempPathFactory) -> Ros2:
    """The real ``ros2`` installed into this venv from the shared sources (once per session).

    Skipped with the reason where the shared folder is absent; under CI that is a failure.
    """
    try:
        source = shared_dir()
    except Unavailable as exc:
        if in_ci():
            pytest.fail(f"CI must run the ros2 CLI tests: {exc}")
        pytest.skip(str(exc))
    setup = install(source)
    return Ros2(sourced_environment(setup), tmp_path_factory.mktemp("ros2cli"))


@pytest.fixture(scope="module")
def module_tmp(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A temporary folder shared by the tests of one module."""
    return tmp_path_factory.mktemp(Path(str(request.node.name)).stem)


@pytest.fixture(scope="module")
def module_domain() -> Iterator[int]:
    """A ROS domain id reserved for one module's graph."""
    from harness import reserve_domain_id

    with reserve_domain_id() as domain:
        yield domain
