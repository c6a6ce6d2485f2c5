"""Visible light communication: decoding lamp IDs from rolling-shutter stripes."""
