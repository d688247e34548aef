"""Production: turning retargeted poses into rig poses, keys, live sessions and batch jobs.

Everything here is bpy-free numpy, so headless tests drive it directly; ``blender/bake.py``,
``blender/live_ops.py`` and ``blender/batch.py`` are the thin Blender shells around it.

- ``rig_pose``: canonical avatar poses -> the rig's pose-bone basis matrices;
- ``keys``: key channels per rotation mode, quaternion continuity, key reduction;
- ``live``: :class:`LiveSession`, whose ``tick()`` the modal operator calls;
- ``jobs``: the batch of takes x avatars run as a pool of processes;
- ``farm``: the same batch as a farm job (an Open Job Description bundle and a commands list),
  its idempotent tasks and the collection of their reports.
"""
