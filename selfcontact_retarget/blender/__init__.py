"""The Blender side: the only package of the project that imports bpy or mathutils.

Modules:
- ``registration``: registers and unregisters every class and root property below.
- ``properties``: the root property groups ``Object.selfcontact`` and ``Scene.selfcontact`` and
  their typed accessors.
- ``avatar_ops``: operators on avatars (armatures).
- ``panels``: the "Self-Contact" tab of the 3D viewport sidebar.
"""
