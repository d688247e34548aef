"""Tests that need the bpy module; each module skips itself where bpy is not installed."""
