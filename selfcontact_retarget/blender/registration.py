"""Register and unregister every Blender class and root property of the extension.

:func:`register` is safe to call twice (the second call does nothing) and rolls back what it had
registered if one class fails; :func:`unregister` removes everything in reverse order and is a
no-op when nothing is registered, so a disable after a failed enable never raises a second error.
"""

import logging

import bpy

from .avatar_ops import OPERATOR_CLASSES
from .avatar_panels import AVATAR_PANEL_CLASSES
from .bake import BAKE_OPERATOR_CLASSES
from .calibration_ops import CALIBRATION_OPERATOR_CLASSES
from .calibration_panels import CALIBRATION_PANEL_CLASSES
from .live_ops import LIVE_OPERATOR_CLASSES
from .live_panels import LIVE_PANEL_CLASSES
from .panels import PANEL_CLASSES
from .properties import (
    PROPERTY_GROUP_CLASSES,
    register_root_properties,
    unregister_root_properties,
)
from .takes import TAKE_OPERATOR_CLASSES

__all__ = ["CLASSES", "is_registered", "register", "unregister"]

logger = logging.getLogger(__name__)

# Registration order: property groups before the pointers that use them, operators before the
# panels whose buttons call them. Unregistration runs in reverse.
CLASSES: tuple[type, ...] = (*PROPERTY_GROUP_CLASSES, *OPERATOR_CLASSES, *BAKE_OPERATOR_CLASSES,
                             *TAKE_OPERATOR_CLASSES,
                             *LIVE_OPERATOR_CLASSES, *PANEL_CLASSES, *AVATAR_PANEL_CLASSES,
                             *LIVE_PANEL_CLASSES, *CALIBRATION_OPERATOR_CLASSES,
                             *CALIBRATION_PANEL_CLASSES)

_registered: list[type] = []


def is_registered() -> bool:
    """Whether :func:`register` has run (and :func:`unregister` has not since)."""
    return bool(_registered)


def register() -> None:
    """Register all classes, then the root properties ``Object/Scene.selfcontact``."""
    if _registered:
        logger.debug("already registered; register() does nothing")
        return
    try:
        for cls in CLASSES:
            bpy.utils.register_class(cls)
            _registered.append(cls)
        register_root_properties()
    except Exception:
        logger.exception("registration failed; rolling back %d classes", len(_registered))
        _unregister_all()
        raise
    logger.info("registered %d classes", len(_registered))


def unregister() -> None:
    """Remove the root properties, then unregister the classes in reverse order."""
    if not _registered:
        logger.debug("not registered; unregister() does nothing")
        return
    count = len(_registered)
    _unregister_all()
    logger.info("unregistered %d classes", count)


def _unregister_all() -> None:
    unregister_root_properties()
    errors: list[str] = []
    while _registered:
        cls = _registered.pop()
        try:
            bpy.utils.unregister_class(cls)
        except RuntimeError as error:
            errors.append(f"{cls.__name__}: {error}")
    if errors:
        raise RuntimeError("could not unregister: " + "; ".join(errors))
