"""Fixtures shared by the bpy test modules. Nothing here imports bpy when the module is
collected: each test module skips itself where bpy is missing, and the imports that need it
happen only when a fixture runs."""

import pytest


@pytest.fixture(scope="module")
def registered():
    """The extension registered for the whole module, then left as it was found (a module may
    define its own ``registered`` with other clean-up)."""
    import selfcontact_retarget
    from selfcontact_retarget.blender import registration

    was = registration.is_registered()
    selfcontact_retarget.register()
    yield
    if not was:
        selfcontact_retarget.unregister()
