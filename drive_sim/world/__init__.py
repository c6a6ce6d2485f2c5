"""The world a drive happens in: the scenario file and its catalog, the road and highway-env's traffic, the ego's trajectory, what the lamps broadcast."""
