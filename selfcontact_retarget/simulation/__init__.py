"""The virtual performer: a simulated person with a known true body, wearing trackers and
gloves, performing scripted motions. Never imports bpy.

- :mod:`.bodies`: ``performer_body(preset)`` -> :class:`~.bodies.Performer` (the true
  BodyModel and standing sacrum height) for ``default``, ``child``, ``heavy``, ``tall`` or
  explicit :class:`~.bodies.PerformerParameters`.
- :mod:`.wearables`: tracker mounts, fingertip markers and flex sensors, and
  :class:`~.wearables.NoiseSettings` (``realistic`` or ``none``).
- :mod:`.motions`: every calibration gesture, the scripted self-contacts and free motion.
- :mod:`.bvh`: real captured motion from a BVH file.
- :mod:`.session`: ``simulate(...)`` -> a whole :class:`~.session.Session` in memory (true
  profiles, one recording per calibration step, the performance, ground-truth contacts), and
  ``simulate_session(out_dir, ...)`` / ``write_session`` for the session folder that
  ``python -m selfcontact_retarget simulate`` writes.

``devices/simulated.py`` streams a performance live as ``sim://BODY?seed=&script=&noise=``.
"""
