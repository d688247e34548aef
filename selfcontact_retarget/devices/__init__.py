"""Tracking sources behind one small protocol (DESIGN.md section 7). Never imports bpy.

``open_source("vmc://127.0.0.1:39539")`` opens one source, ``open_sources([...])`` merges several
into one TrackerFrame stream; see :mod:`.sources` for the protocol and docs/devices.md for the
schemes."""

from .source_base import Source, SourceError, SourceState, SourceStatus
from .sources import (
    MergedSource,
    make_source,
    open_source,
    open_sources,
    parse_spec,
    register_scheme,
)

__all__ = [
    "MergedSource", "Source", "SourceError", "SourceState", "SourceStatus", "make_source",
    "open_source", "open_sources", "parse_spec", "register_scheme",
]
