"""Calibration of performers (self-touch captures, Appendix B) and avatars (rig and mesh,
Appendix C). Pure numpy; the avatar side takes its ray casts as an injected function."""
