"""Shared by every test folder."""

import logging
import os
import sys

import pytest


@pytest.fixture(autouse=True)
def _project_logging_reset():
    """Puts the project logger back to its default level after each test: module fixtures
    quieten it while they simulate whole sessions (and the CLI sets it from its flags), and a
    later test that checks a warning must still see it."""
    yield
    logging.getLogger("selfcontact_retarget").setLevel(logging.NOTSET)


_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session, exitstatus) -> None:
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config) -> None:
    """Leave at once once the results are out (the summary printed, the JUnit report written)
    where bpy 4.5 was imported: its module can hang the interpreter's exit for good."""
    if _EXIT_STATUS and "bpy" in sys.modules and sys.version_info < (3, 12):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
