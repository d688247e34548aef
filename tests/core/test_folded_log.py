"""Repeated tracking events folded: the first of each 5 s window as it comes, the rest as one
line of counts when the window closes; the CLI's handler prints the package's INFO and only
other libraries' warnings."""

from __future__ import annotations

import logging

from selfcontact_retarget.cli import configure_logging
from selfcontact_retarget.core.folded_log import FoldedLog


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_flickering_tracker_gives_two_lines_per_window(caplog):
    caplog.set_level(logging.INFO, logger="folding")
    clock = _Clock()
    log = FoldedLog(logging.getLogger("folding"), "tracking", window=5.0, clock=clock)
    for k in range(40):  # a loss and a return every 0.25 s for 10 s
        clock.now = 0.25 * k
        log.event(logging.WARNING, "lost" if k % 2 == 0 else "back", f"t{k % 3}", "event %d", k)
    log.flush()
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.INFO]
    assert lines == [
        "event 0",
        "tracking: 19 more tracking events within 4.8 s (back 10, lost 9: t1, t2, t0; -v lists "
        "them)",
        "event 20",
        "tracking: 19 more tracking events within 4.8 s (back 10, lost 9: t0, t1, t2; -v lists "
        "them)",
    ]
    assert len([r for r in caplog.records if r.levelno == logging.DEBUG]) == 0  # not captured
    log.flush()
    assert len(caplog.records) == 4  # nothing more to say


def test_the_command_lines_handler_keeps_other_libraries_to_warnings(capsys):
    configure_logging(verbose=False)
    try:
        logging.getLogger("glTFImporter").info("Data are loaded")
        logging.getLogger("glTFImporter").warning("more than 4 joint influences")
        logging.getLogger("selfcontact_retarget.blender.batch").info("retargeting")
        logging.getLogger("selfcontact_retarget.blender.batch").debug("details")
        err = capsys.readouterr().err.splitlines()
        assert err == ["WARNING: more than 4 joint influences", "INFO: retargeting"]
        configure_logging(verbose=True)
        logging.getLogger("glTFImporter").info("Data are loaded")
        assert capsys.readouterr().err.splitlines() == ["INFO: Data are loaded"]
    finally:
        root = logging.getLogger()
        for handler in [h for h in root.handlers if getattr(h, "_selfcontact", False)]:
            root.removeHandler(handler)
        root.setLevel(logging.WARNING)
