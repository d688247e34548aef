"""The small versioned JSON documents of a device setup (role maps, alignments, HID report maps):
reading one from a file, checking its ``format`` and ``version`` header, writing it atomically.

Each caller passes what the document is called ("role map") and its own error class, so the
messages name the document and the caller's ``except`` still catches them."""

from __future__ import annotations

import json
import os
from typing import Any

from ..core.formats.files import read_json, write_text_atomically


def read_json_document(path: str | os.PathLike[str], what: str,
                       error: type[ValueError]) -> Any:
    """The parsed JSON of the file at ``path``; ``error`` naming ``what`` when it cannot be read
    or is not JSON the project reads (not UTF-8, nested absurdly deep, too large: see
    core/formats/files.py)."""
    try:
        return read_json(path, error)
    except error as exc:
        raise error(f"{what} {exc}") from None


def check_document_header(data: Any, source: str, document_format: str, version: int,
                          what: str, error: type[ValueError]) -> dict[str, Any]:
    """``data`` itself once it is a JSON object of ``document_format`` at ``version``; else
    ``error`` saying what was expected (``source`` names where the document came from)."""
    if not isinstance(data, dict) or data.get("format") != document_format:
        raise error(f"{source}: expected a JSON object with \"format\": \"{document_format}\"")
    if data.get("version") != version:
        raise error(f"{source}: {what} version {data.get('version')!r} is not supported (this "
                    f"version reads {version})")
    return data


def write_json_document(document: Any, path: str | os.PathLike[str], *,
                        sort_keys: bool = False) -> None:
    """Write ``document`` as JSON to ``path`` atomically (a unique temporary file, synced, then
    renamed over it: a crash never leaves half a file, concurrent writers never collide)."""
    write_text_atomically(path, json.dumps(document, indent=1, sort_keys=sort_keys))
