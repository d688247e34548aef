"""The ``calibrate-avatar`` command, headless: open a .blend, calibrate its armature, write the
avatar profile and say what was found. Registration is imported here, never by the modules that
registration itself imports (no import circle)."""

import logging
import time
from collections.abc import Callable
from pathlib import Path

from ..core.formats.profiles import AvatarProfile, save_profile
from .avatar_ops import calibrate_file
from .registration import extension_registered

logger = logging.getLogger(__name__)


def run_calibrate_avatar_command(path: Path, out: Path, armature: str | None, preset: str,
                                 say: Callable[[str], None], bone_map: Path | None = None) -> int:
    """The ``calibrate-avatar`` command: load, calibrate, write the profile, and ``say`` the
    detected rig, the unmapped bones and the time taken. Returns the exit status."""
    # The profile is stored on the armature on the way (as in the UI), which needs the
    # extension's properties.
    with extension_registered():
        return _calibrate_and_report(path, out, armature, preset, say, save_profile, bone_map)


def _calibrate_and_report(path: Path, out: Path, armature: str | None, preset: str,
                          say: Callable[[str], None],
                          save: Callable[[AvatarProfile, Path], None],
                          bone_map: Path | None = None) -> int:
    last = [-1.0]

    def progress(fraction: float, text: str) -> None:
        if fraction - last[0] >= 0.2 or fraction >= 1.0:
            last[0] = fraction
            logger.info("calibrating: %3.0f%% %s", 100 * fraction, text)

    start = time.perf_counter()
    try:
        result = calibrate_file(path, armature, preset, progress, bone_map)
    except ValueError:
        say(f"time taken: {time.perf_counter() - start:.2f} s (failed)")
        raise
    mapping = result.mapping
    topo = mapping.topology
    assert topo is not None
    save(result.calibration.profile, out)
    say(f"armature: {result.armature}")
    say(f"detected rig: {mapping.preset} (score {mapping.score:.2f}); {topo.vertebrae} "
        f"vertebrae, clavicles on vertebra {topo.clavicle_vertebra}, "
        f"{'with' if topo.fingers else 'without'} fingers")
    say("unmapped bones: none" if not mapping.unmapped else
        f"unmapped bones: {', '.join(mapping.unmapped)}")
    for note in mapping.notes:
        say(f"note: {note}")
    for warning in result.calibration.warnings:
        say(f"warning: {warning}")
    for error in result.calibration.errors:
        say(f"error: {error}")
    say(f"rays cast: {result.calibration.rays}")
    say(f"time taken: {result.seconds:.2f} s")
    say(f"wrote {out}")
    # The profile is written all the same (what was measured stays usable); the status says a
    # part was left out.
    return 1 if result.calibration.errors else 0
