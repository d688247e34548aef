"""Shared by every test folder."""

import logging

import pytest


@pytest.fixture(autouse=True)
def _project_logging_reset():
    """Puts the project logger back to its default level after each test: module fixtures
    quieten it while they simulate whole sessions (and the CLI sets it from its flags), and a
    later test that checks a warning must still see it."""
    yield
    logging.getLogger("selfcontact_retarget").setLevel(logging.NOTSET)
