"""numba for the core's kernel modules: whether it is there, and the one way they compile.

numba caches a compiled function on disk, keyed on the source file that defines it; it does not
notice a change to a compiled function it calls from another file. The kernel modules call one
another's loops (``kernels.solver`` calls ``kernels.ik`` and ``kernels.surface``), so a cache
keyed on one file could serve a kernel compiled with the old version of a loop it calls. Every
kernel is therefore cached in a folder named after a digest of all the modules of the
``kernels`` package: an edit to any of them starts a fresh cache, and an unchanged checkout
reuses the one it made.

The cache lives under ``NUMBA_CACHE_DIR`` when that is set, else in the user's cache folder
(``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%``
on Windows) rather than beside the sources, which an installed extension may not be able to
write; where that folder cannot be made, numba falls back to its own locations.

Inside that folder each kernel module's functions sit under the module's name in the package
(``core.kernels.ik``), not under a hash of the folder it was loaded from as numba's own
locators file them: the same sources installed somewhere else (a new extension folder, a
second checkout) find the kernels already compiled. numba still checks each cached function
against a hash of its source file's contents, so an edited module compiles afresh.

The kernels are the only implementation of the formulas they hold (the readable numpy
references they are tested against live in the tests). Where numba cannot be imported,
:func:`jit` returns the function itself and the same code runs as plain Python: the same
results, slower. :func:`use_kernels` switches to that plain-Python run in a process that has
numba (a test, ``bench --numpy``): every kernel the package's modules name is swapped for its
Python function and back, so a kernel's calls to other kernels run uncompiled too.
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

logger = logging.getLogger(__name__)

try:
    import numba
    from numba.core import config as numba_config
except ImportError as _error:  # a Python without the wheel: the kernels run as plain Python
    numba = None
    numba_config = None
    logger.info("numba is not importable (%s): the kernels run uncompiled", _error)

AVAILABLE: bool = numba is not None
"""Whether numba could be imported (the kernels can be compiled)."""

NUMBA_VERSION: str | None = None if numba is None else numba.__version__

PACKAGE_DIR = Path(__file__).resolve().parent

F = TypeVar("F", bound=Callable[..., Any])


KERNELS_DIR = PACKAGE_DIR / "kernels"


def kernel_sources(folder: Path = KERNELS_DIR) -> list[Path]:
    """The kernel modules of ``folder`` (every ``*.py`` of the kernels package), sorted."""
    return sorted(folder.glob("*.py"))


def sources_digest(paths: Iterable[Path]) -> str:
    """A short hex digest of the files' names and contents (16 characters)."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.name.encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


def user_cache_folder() -> Path:
    """The platform's per-user cache folder."""
    home = Path.home()
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
    if sys.platform == "darwin":
        return home / "Library" / "Caches"
    return Path(os.environ.get("XDG_CACHE_HOME") or home / ".cache")


def cache_folder() -> Path:
    """Where this checkout's kernels are cached (see the module's docstring)."""
    root = os.environ.get("NUMBA_CACHE_DIR") or user_cache_folder() / "selfcontact_retarget"
    return Path(root) / f"kernels-{sources_digest(kernel_sources())}"


_CACHE_FOLDER: Path | None = None

PACKAGE_ROOT = PACKAGE_DIR.parent
"""The package's own folder: the kernel modules under it are filed by their name in it."""


_JITTED: set[Any] = set()
"""The code objects of the functions :func:`jit` compiled (the locator files only those)."""


def cache_subfolder(source: str | os.PathLike[str], root: Path = PACKAGE_ROOT) -> str:
    """The folder name (in the cache folder) of the kernels defined in ``source``: the module's
    dotted name under ``root`` ("core.kernels.ik"), the same wherever the package is; a file
    outside ``root`` gets its stem and a hash of its full path."""
    path = Path(source).resolve()
    try:
        relative = path.relative_to(root.resolve())
    except ValueError:
        return f"{path.stem}-{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
    return ".".join(relative.with_suffix("").parts)


def _package_locator() -> type | None:
    """numba's user-provided-folder locator, filing this package's kernels under
    :func:`cache_subfolder` in :func:`cache_folder` (see the module's docstring); None where
    numba's caching module lacks the classes it builds on."""
    from numba.core import caching

    base = getattr(caching, "UserProvidedCacheLocator", None) or getattr(
        caching, "_UserProvidedCacheLocator", None)
    if base is None:
        return None

    class PackageCacheLocator(base):  # type: ignore[misc, valid-type]
        """Caches a kernel of this package in the shared folder under its module's name."""

        def __init__(self, py_func: Any, py_file: str) -> None:
            super().__init__(py_func, py_file)
            assert _CACHE_FOLDER is not None
            self._cache_path = str(_CACHE_FOLDER / cache_subfolder(py_file))

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            # (numba's own from_function asks for its CACHE_DIR setting, which stays unset)
            if (_CACHE_FOLDER is None or getattr(py_func, "__code__", None) not in _JITTED
                    or not os.path.exists(py_file)):
                return None
            locator = cls(py_func, py_file)
            try:
                locator.ensure_cache_path()
            except OSError:  # the folder cannot be made: numba's own locators take over
                return None
            return locator

    return PackageCacheLocator


def _install_locator() -> None:
    """Put the package's locator first in numba's list (once); other numba users' functions
    fall through it to numba's own locators."""
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    classes = getattr(impl, "_locator_classes", None)
    if classes is None or any(getattr(c, "__name__", "") == "PackageCacheLocator"
                              for c in classes):
        return
    locator = _package_locator()
    if locator is None:
        logger.debug("numba's caching has no user-provided locator: kernels are cached by "
                     "numba's own locators")
        return
    classes.insert(0, locator)


class _Kernel(NamedTuple):
    python: Callable[..., Any]
    compiled: Any


_KERNELS: dict[int, _Kernel] = {}
"""Every kernel :func:`jit` made, by the id of its Python function and of its compiled one
(the registry keeps both alive, so the ids stay theirs)."""

_COMPILED: list[bool] = [AVAILABLE]
"""Whether the kernels run compiled now (:func:`use_kernels`)."""


def jit(function: F) -> F:
    """``function`` compiled by numba at its first call (for the argument types it gets),
    releasing the GIL and cached in :func:`cache_folder`; ``function`` itself without numba,
    and while :func:`use_kernels` has the kernels run uncompiled."""
    if numba is None:
        return function
    global _CACHE_FOLDER
    if _CACHE_FOLDER is None:
        _CACHE_FOLDER = cache_folder()
    _install_locator()
    _JITTED.add(function.__code__)
    dispatcher = numba.njit(cache=True, nogil=True)(function)
    kernel = _Kernel(function, dispatcher)
    _KERNELS[id(function)] = _KERNELS[id(dispatcher)] = kernel
    return dispatcher if _COMPILED[0] else function


def _bind(on: bool) -> None:
    """Every kernel named in a module of the package bound as compiled (True) or as its Python
    function (False): a kernel's calls resolve to its module's names when it runs as Python."""
    package = __name__.partition(".")[0]
    for name, module in list(sys.modules.items()):
        if module is None or not (name == package or name.startswith(package + ".")):
            continue
        names = vars(module)
        for key, value in list(names.items()):
            kernel = _KERNELS.get(id(value))
            if kernel is not None and (value is kernel.python or value is kernel.compiled):
                names[key] = kernel.compiled if on else kernel.python


def kernels_cached(module: str = "core.kernels.solver") -> bool:
    """Whether kernel module ``module`` (dotted, under the package) has compiled kernels in
    :func:`cache_folder` already (so a first call loads rather than compiles)."""
    return AVAILABLE and any((cache_folder() / module).glob("*.nbi"))


def use_kernels(on: bool) -> None:
    """Run every kernel compiled (True, numba needed) or as the plain Python it is written in
    (False), as where numba is not installed: the same code and results, far slower. Kernels
    decorated later start in the same state."""
    if on and not AVAILABLE:
        raise RuntimeError("the compiled kernels need numba, which could not be imported")
    _COMPILED[0] = bool(on) and AVAILABLE
    _bind(_COMPILED[0])


def running_compiled() -> bool:
    """Whether the kernels run compiled now (False without numba)."""
    return _COMPILED[0]
