"""The receiver: what a car runs. Frames in, vehicle pose out.

This package never imports ``drive_sim`` and never sees simulator truth
(../shared/DESIGN.md). Modules read like the pipeline:

- ``geometry``  frames and transforms (world, vehicle, camera), rotations
- ``camera``    camera intrinsics, rolling-shutter timing, rig mounting, projection
- ``lamps``     the lamp map (id -> world position, emitting face)
- ``records``   the records that cross module boundaries (observations, fixes, failures)
- ``detect``    LED detection (paper Algorithm 2)
- ``dlt``       single-camera DLT and the paper's fused two-camera DLT (Eq. 3-18)
- ``rig``       the rig solver (known intrinsics and mounting, rolling-shutter aware)
- ``tracking``  the Kalman stage (filterpy)
- ``obsfile``   OBS.json in, FIXES.json out
"""
