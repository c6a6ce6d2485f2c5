"""The drive simulator: lit road, vehicle trajectories, rolling-shutter frames,
the drive loop, Rerun recordings and the command line.

It may import ``positioning``'s data types (camera model, lamp map) so both speak one
language; truth flows from here only into metrics and recordings.
"""
