"""The virtual performer: a simulated person with a known true body, wearing trackers and
gloves, performing scripted motions. Never imports bpy."""
