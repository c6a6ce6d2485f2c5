"""The receiver: what a car runs. Frames in, vehicle pose out.

This package never imports ``drive_sim`` and never sees simulator truth
(../shared/DESIGN.md). Modules read like the pipeline:

- ``receiver``  the car's frame pipeline (``Receiver.step``: detect, demodulate, identify,
                every solver, tracking) and its configuration (``ReceiverConfig``)
- ``geometry``  frames and transforms (world, vehicle, camera), rotations
- ``camera``    camera intrinsics (lens distortion included), rolling-shutter timing, rig
                mounting, projection
- ``lamps``     the lamp map (id -> world position, emitting face, broadcast code or tone)
- ``records``   the records that cross module boundaries (observations, fixes, failures)
- ``detect``    LED detection (paper Algorithm 2, its real-time and tracked paths)
- ``vlc/``      the lamps' IDs from the light: the broadcast standard (``scheme``), the
                Manchester packet, the stripe and frame-rate decoders, the identifier
                (tracking, association through the map), tones and photos
- ``compensation``  rolling-shutter compensation (Lemma 1, Eq. 13-14): row times, lamp shifts
- ``dlt``       single-camera DLT and the paper's fused two-camera DLT (Eq. 3-18)
- ``rig``       the rig solver (known intrinsics and mounting, rolling-shutter aware)
- ``poselib_solver``  PoseLib's generalized absolute pose as a solver (optional)
- ``solvers``   the solver registry (names, families, typed options; "add a solver")
- ``tracking``  the Kalman stage (filterpy)
- ``crlb``      the Cramér-Rao bound of a frame's lamps
- ``locate``    one photo, any pose: a camera's 6-DoF pose from the lamps it decodes
- ``calibration``, ``config``, ``drivelog``, ``obsfile``, ``textfile``  the receiver's
                files: camera and rig files, receiver.toml, logged drives, OBS.json /
                FIXES.json, atomic writes
"""
