"""The drive simulator, in the order a drive runs:

- ``world``    the scenario file and the world it describes: road, traffic, the ego's
               trajectory, what the lamps broadcast
- ``camera``   what the cameras see: the rolling-shutter renderers and the exposure model
- ``run``      one drive: the loop (render, the receiver's ``Receiver.step``, score), the
               car's sensors, faults, the truth oracle, checks, replays of logged drives
- ``output``   what a run leaves: the Rerun recording, live viewers, plots, output paths
- ``studies``  experiments over it: the paper's sweeps and report, the benchmark, comparisons
- ``cli``      the ``drive-sim`` command layer (argument parsing over the packages above)

It may import ``positioning``'s data types (camera model, lamp map) so both speak one
language; truth flows from here only into metrics and recordings.
"""
