"""What a run leaves: the Rerun recording, live viewers, the PNG plot, progress, output paths."""
