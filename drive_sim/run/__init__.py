"""One drive: the loop that renders, hands the frames to the receiver and scores it; the car's sensors, the faults, the truth oracle, the checks, the scores, replays of logged drives, signals."""
