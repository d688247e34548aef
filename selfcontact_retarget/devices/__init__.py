"""Tracking sources behind one small protocol (DESIGN.md section 7). Never imports bpy."""
