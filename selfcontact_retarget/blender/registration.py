"""Register and unregister every Blender class and root property of the extension.

:func:`register` is safe to call twice (the second call does nothing) and rolls back what it had
registered if one class fails; :func:`unregister` removes everything in reverse order and is a
no-op when nothing is registered, so a disable after a failed enable never raises a second error.
"""

import logging
from collections.abc import Iterator
from contextlib import contextmanager

import bpy

from .avatar_ops import OPERATOR_CLASSES
from .avatar_panels import AVATAR_PANEL_CLASSES
from .bake import BAKE_OPERATOR_CLASSES
from .bone_map_ops import BONE_MAP_OPERATOR_CLASSES
from .calibration_ops import CALIBRATION_OPERATOR_CLASSES
from .calibration_panels import CALIBRATION_PANEL_CLASSES
from .kernel_wait import start_warmup, stop_warmup
from .live_ops import LIVE_OPERATOR_CLASSES
from .live_panels import LIVE_PANEL_CLASSES
from .panels import PANEL_CLASSES
from .properties import (
    PROPERTY_GROUP_CLASSES,
    register_root_properties,
    unregister_root_properties,
)
from .registry import REGISTERED, is_registered
from .takes import TAKE_OPERATOR_CLASSES
from .trackers import TRACKER_CLASSES, close_sources

__all__ = ["CLASSES", "extension_registered", "is_registered", "register", "unregister"]

logger = logging.getLogger(__name__)

# Registration order: property groups before the pointers that use them, operators before the
# panels whose buttons call them. Unregistration runs in reverse.
CLASSES: tuple[type, ...] = (*PROPERTY_GROUP_CLASSES, *OPERATOR_CLASSES, *BONE_MAP_OPERATOR_CLASSES,
                             *BAKE_OPERATOR_CLASSES, *TAKE_OPERATOR_CLASSES,
                             *LIVE_OPERATOR_CLASSES, *PANEL_CLASSES, *AVATAR_PANEL_CLASSES,
                             *LIVE_PANEL_CLASSES, *CALIBRATION_OPERATOR_CLASSES,
                             *CALIBRATION_PANEL_CLASSES, *TRACKER_CLASSES)

def register() -> None:
    """Register all classes, then the root properties ``Object/Scene.selfcontact``."""
    if REGISTERED:
        logger.debug("already registered; register() does nothing")
        return
    try:
        for cls in CLASSES:
            bpy.utils.register_class(cls)
            REGISTERED.append(cls)
        register_root_properties()
    except Exception:
        logger.exception("registration failed; rolling back %d classes", len(REGISTERED))
        _unregister_all()
        raise
    logger.debug("registered %d classes", len(REGISTERED))
    start_warmup()


def unregister() -> None:
    """Remove the root properties, then unregister the classes in reverse order."""
    if not REGISTERED:
        logger.debug("not registered; unregister() does nothing")
        return
    count = len(REGISTERED)
    stop_warmup()
    close_sources()
    _unregister_all()
    logger.debug("unregistered %d classes", count)


def _unregister_all() -> None:
    unregister_root_properties()
    errors: list[str] = []
    while REGISTERED:
        cls = REGISTERED.pop()
        try:
            bpy.utils.unregister_class(cls)
        except RuntimeError as error:
            errors.append(f"{cls.__name__}: {error}")
    if errors:
        raise RuntimeError("could not unregister: " + "; ".join(errors))


@contextmanager
def extension_registered() -> Iterator[None]:
    """The extension registered for a headless command (its properties hold the stored
    profiles), and unregistered after unless it was registered before: a bpy 4.5 module
    otherwise hangs at exit."""
    registered_here = not is_registered()
    register()
    try:
        yield
    finally:
        if registered_here:
            unregister()
