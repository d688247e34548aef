"""Which of the extension's Blender classes are registered now.

:mod:`.registration` writes this list; draw handlers and operators read it through
:func:`is_registered`. It imports no other module of ``blender/``, so that the modules whose
classes registration collects never import registration back (no import circle)."""

REGISTERED: list[type] = []
"""The classes registered now, in registration order."""


def is_registered() -> bool:
    """Whether the extension's classes are registered (register ran and unregister has not)."""
    return bool(REGISTERED)
