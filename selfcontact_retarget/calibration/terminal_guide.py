"""A guided calibration session in a terminal: the instruction of each step, Enter to
capture, and one-letter commands to skip, redo or compute."""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Iterable

from .session import (
    CaptureSession,
)
from .session_state import (
    Phase,
    StepStatus,
)
from .user_steps import UserCalibration

log = logging.getLogger(__name__)

# ------------------------------------------------------------------ in a terminal

TERMINAL_HELP = ("Enter: capture (or stop a motion)   s: skip   r STEP: redo STEP   "
                 "g STEP: do STEP   c: compute now   q: quit")


def guide_in_terminal(session: CaptureSession, profile_path: str | os.PathLike[str],
                      commands: Iterable[str] | None, say, rounds: int = 3,
                      tick_seconds: float = 1.0 / 60.0, sleep=None) -> UserCalibration | None:
    """Run ``session`` as a terminal program: ``commands`` are the lines typed (read on a
    thread; None: only the frames' buttons trigger), ``say`` prints a line. When every step is
    captured the profile is computed; steps it refuses are asked for again, up to ``rounds``
    computations; then the profile is saved to ``profile_path`` and returned (None when the
    performer quit before any computation). ``sleep`` waits between ticks (``time.sleep``)."""
    import queue
    import time

    wait = time.sleep if sleep is None else sleep
    typed: queue.Queue[str | None] = queue.Queue()
    if commands is not None:
        def read() -> None:
            try:
                for line in commands:
                    typed.put(line.strip())
            except (OSError, ValueError) as error:  # no terminal: the buttons still work
                log.info("no typed commands: %s", error)
            typed.put(None)

        threading.Thread(target=read, name="calibration commands", daemon=True).start()
    session.start()
    say(TERMINAL_HELP)
    last_line = ""
    last_progress = -1
    result: UserCalibration | None = None
    computed = 0
    quit_now = False
    while not quit_now:
        while not typed.empty():
            line = typed.get()
            if line is None:
                continue  # input closed: the glove buttons still work
            word, _, arg = line.partition(" ")
            try:
                if word == "":
                    session.trigger()
                elif word == "s":
                    session.skip()
                elif word in ("r", "g") and arg:
                    (session.redo if word == "r" else session.select)(arg.strip())
                elif word == "c":
                    result = session.compute_profile()
                    computed += 1
                    _say_verdicts(session, say)
                elif word == "q":
                    quit_now = True
                else:
                    say(f"? {line!r}; {TERMINAL_HELP}")
            except (KeyError, RuntimeError) as error:
                say(str(error).strip('"'))
        session.tick()
        progress = session.progress
        if progress is not None and progress.phase is Phase.RECORDING:
            # A progress line every tenth of the way, not every frame.
            decile = int(10 * progress.fraction)
            if decile != last_progress:
                last_progress = decile
                say(f"  {progress.text}")
        elif session.message != last_line:
            last_line = session.message
            last_progress = -1
            say(session.message)
        if session.complete and not session.recording:
            result = session.compute_profile()
            computed += 1
            _say_verdicts(session, say)
            if session.complete or computed >= rounds:
                break
        wait(tick_seconds)
    session.close()
    if result is None:
        return None
    session.save_profile(profile_path)
    say(f"wrote {profile_path}")
    return result


def _say_verdicts(session: CaptureSession, say) -> None:
    bad = [st for st in session.states if st.status is StepStatus.REDO]
    for st in bad:
        say(f"  redo {st.name}: {st.reason}")
    say(session.message)
