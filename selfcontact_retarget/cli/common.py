"""What every command shares: :class:`Command`, the one-line :class:`CommandError`, the
package's logger, and the ``--force`` and ``--map`` options with the outputs checked by them."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("selfcontact_retarget")


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class CommandError(Exception):
    """A failure to report on one line (the input is bad, the work could not be done)."""


def _force_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true",
                        help="replace outputs that exist (atomically); without it the command "
                        "refuses to overwrite anything")


def _output(args: argparse.Namespace, option: str, inputs: Sequence[object] = ()) -> Path:
    """The path of output ``option`` ("out", "report") once it may be written; checked
    before the work starts (see core/formats/files.py's check_output)."""
    from ..core.formats.files import check_output

    return check_output(getattr(args, option), force=args.force,
                        inputs=[Path(str(i)) for i in inputs if i is not None],
                        option=f"--{option}")


def _map_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, metavar="FILE", dest="bone_map",
                        help="a bone map file (JSON, saved from the panel's Save Preset) to map "
                        "the avatar with instead of detecting its rig")
