"""Visible-light communication: what the lamps broadcast and how the receiver reads it
from the light (``packet``: the Manchester packet format both ends share;
``stripes``: the rolling-shutter stripe decoder; ``identify``: blob tracking,
map-based association and the ID each blob gets; ``tones``: Luxapose's square-wave
tones, and ``photo``: decoding the lamps of one photo)."""
