"""The receiver: what a car runs. Frames in, vehicle pose out.

This package never imports ``drive_sim`` and never sees simulator truth
(../shared/DESIGN.md). Modules read like the pipeline:

- ``geometry``  frames and transforms (world, vehicle, camera), rotations
- ``camera``    camera intrinsics, rolling-shutter timing, rig mounting, projection
- ``lamps``     the lamp map (id -> world position, emitting face)
- ``records``   the records that cross module boundaries (observations, fixes, failures)
- ``detect``    LED detection (paper Algorithm 2)
- ``compensation``  rolling-shutter compensation (Lemma 1, Eq. 13-14): row times, lamp shifts
- ``dlt``       single-camera DLT and the paper's fused two-camera DLT (Eq. 3-18)
- ``rig``       the rig solver (known intrinsics and mounting, rolling-shutter aware)
- ``poselib_solver``  PoseLib's generalized absolute pose as a solver (optional)
- ``solvers``   the solver registry (names, families, typed options; "add a solver")
- ``tracking``  the Kalman stage (filterpy)
- ``receiver``  the car's frame loop (priors, every solver, tracking)
- ``obsfile``   OBS.json in, FIXES.json out
"""
