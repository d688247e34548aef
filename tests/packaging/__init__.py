"""Tests of the packaging: the extension build script and the package's import rules."""
