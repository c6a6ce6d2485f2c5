"""What the cameras see: the rolling-shutter renderers (the fast one and the literal Algorithm 1), the exposure model and its sensor noise, the truth projection, stills of any pose."""
