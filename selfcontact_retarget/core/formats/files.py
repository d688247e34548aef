"""Reading outside JSON without crashing its reader, and writing outputs safely.

Reading (:func:`read_json`, :func:`parse_json`): a file that is not UTF-8, not JSON, nested
absurdly deep, larger than :data:`MAX_JSON_BYTES` or holding numbers no float can hold gives the
caller's own error class with one line saying so; integers longer than :data:`MAX_INT_DIGITS`
digits read as floats (so a 401-digit number is ``inf`` and fails the caller's "finite number"
check instead of overflowing deep inside).

Writing: :func:`check_output` refuses, before any work, an output that exists (unless
``force``) or that is one of the command's inputs;
:func:`atomic_output` (and :func:`write_bytes_atomically`, :func:`write_text_atomically`)
writes to a unique temporary name in the target's folder, syncs it to disk and renames it over
the target, so a reader sees the old file or the new one, never half of one, and concurrent
writers never trip over each other's temporary files (the last rename wins).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

MAX_JSON_BYTES = 256 * 1024 * 1024
"""The largest JSON document read (a profile is a few hundred kB)."""

MAX_JSON_DEPTH = 64
"""Nesting of lists and objects allowed (the project's documents nest under 10)."""

MAX_INT_DIGITS = 18
"""Integers with more digits than this read as floats."""

PathLike = str | os.PathLike[str]


class OutputError(ValueError):
    """An output that must not be written: it exists (and no ``--force``) or it is an input."""


# ---------------------------------------------------------------------------------- reading


def _int_or_float(text: str) -> int | float:
    digits = len(text) - text.startswith("-")
    return int(text) if digits <= MAX_INT_DIGITS else float(text)


def _depth(value: Any) -> int:
    """How deeply ``value``'s lists and objects nest (0 for a scalar), without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Iterable[Any] = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        depth += 1
        deepest = max(deepest, depth)
        if deepest > MAX_JSON_DEPTH:
            return deepest
        stack.extend((child, depth) for child in children)
    return deepest


def parse_json(text: str, source: str, error: type[Exception]) -> Any:
    """The JSON document in ``text``; ``error`` naming ``source`` when it is not one the
    project reads. NaN and Infinity parse (the caller names the field they are in)."""
    try:
        data = json.loads(text, parse_int=_int_or_float)
    except json.JSONDecodeError as exc:
        ending = " (the file looks truncated)" if exc.pos >= len(text.rstrip()) else ""
        raise error(f"{source}: not valid JSON at line {exc.lineno} column {exc.colno}: "
                    f"{exc.msg}{ending}") from None
    except RecursionError:
        raise error(f"{source}: JSON nested deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as exc:  # what json.loads raises beyond its decode errors
        raise error(f"{source}: not valid JSON: {exc}") from None
    if _depth(data) > MAX_JSON_DEPTH:
        raise error(f"{source}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
    return data


def read_text(path: PathLike, error: type[Exception], limit: int = MAX_JSON_BYTES) -> str:
    """The UTF-8 text of the file at ``path`` (a BOM is allowed); ``error`` when it is missing,
    a folder, larger than ``limit`` bytes or not UTF-8."""
    p = Path(path)
    if p.is_dir():
        raise error(f"{p}: is a folder, expected a file")
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise error(f"{p}: no such file") from None
    except OSError as exc:
        raise error(f"{p}: cannot be read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise error(f"{p}: larger than {limit // (1024 * 1024)} MiB; not a file this project "
                    "writes")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None


def read_json(path: PathLike, error: type[Exception]) -> Any:
    """The JSON document in the file at ``path``; ``error`` (one line naming the file) for
    anything :func:`read_text` or :func:`parse_json` refuses."""
    return parse_json(read_text(path, error), str(path), error)


# ---------------------------------------------------------------------------------- writing


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file (through links, or the same path if either
    does not exist yet)."""
    pa, pb = Path(a), Path(b)
    try:
        return pa.samefile(pb)
    except OSError:
        return pa.resolve() == pb.resolve()


def check_output(path: PathLike, *, force: bool = False, inputs: Iterable[PathLike] = (),
                 option: str = "--out") -> Path:
    """``path`` once it may be written: not one of ``inputs``, not a folder, and not an existing
    file unless ``force``; else :class:`OutputError` naming ``option``."""
    out = Path(path)
    for source in inputs:
        if same_file(out, source):
            raise OutputError(f"{option} {out}: that is the input {source}; an input is never "
                              "overwritten, write the output to another file")
    if out.is_dir():
        raise OutputError(f"{option} {out}: is a folder, expected a file to write")
    if out.exists() and not force:
        raise OutputError(f"{option} {out}: already exists; pass --force to replace it")
    return out


@functools.cache
def _file_mode() -> int:
    """The mode a new file gets under the process's umask (mkstemp makes them 0600); read
    once, as reading the umask means setting it."""
    mask = os.umask(0o22)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_output(path: PathLike, mode: str = "wb", encoding: str | None = None
                  ) -> Iterator[IO[Any]]:
    """A file to write ``path``'s new content into: a unique temporary file in the same folder,
    synced and renamed over ``path`` when the block ends without an exception, removed when it
    raises (``path`` then stays as it was)."""
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                    dir=target.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _file_mode())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _sync_folder(target.parent)


def _sync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable where the system allows syncing a folder."""
    if os.name != "posix":
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomically(path: PathLike, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path, "wb") as f:
        f.write(data)


def write_text_atomically(path: PathLike, text: str) -> None:
    """Replace ``path`` with UTF-8 ``text`` atomically (see :func:`atomic_output`)."""
    write_bytes_atomically(path, text.encode("utf-8"))
