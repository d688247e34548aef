"""Self-contact retargeting of tracked performers onto rigged humanoid avatars.

Importing this package never imports bpy: the numpy core, the devices and the command line work
in any Python. Blender calls :func:`register` / :func:`unregister` when the extension is enabled
or disabled; only then is the Blender side (``.blender``) imported.

Every import inside the package is relative, because Blender imports the extension as
``bl_ext.<repository>.selfcontact_retarget``.
"""

from .version import __version__

__all__ = ["__version__", "register", "unregister"]


def register() -> None:
    """Register the extension's Blender classes and properties (called by Blender)."""
    from .blender import registration

    registration.register()


def unregister() -> None:
    """Unregister everything :func:`register` added (called by Blender)."""
    from .blender import registration

    registration.unregister()
