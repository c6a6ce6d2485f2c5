"""One photo of a lamp map from a camera in any pose: the renderer set up for a still.

The drive renderer (``drive_sim.camera.render.CameraRenderer``) mounts a camera on a vehicle
that moves on a flat road (``RigCamera.mounted``, a ``Trajectory``). A still of any
orientation is the same renderer with the vehicle frame *being* the world frame: a
``ConstantTurn`` trajectory at the origin, heading 0 (``world_from_vehicle`` = I; with a
speed, moving along world +Y), and the camera's ``vehicle_from_camera`` its
``world_from_camera`` (``still_camera``). A phone lying on the floor, face up, looking at
a ceiling is ``world_from_camera`` = I: camera z (the optical axis) along world +Z,
image x along world X, image y along world Y (``look_up``). The lamps' faces are
horizontal squares facing down (``positioning.lamps``), as ceiling LEDs are.

What the lamps broadcast (``waveforms``), as ``drive_sim.world.vlc``'s transmitters
(``ChipWaveform``: exact means over each sub-period, so every stripe edge integrates
right):

- ``"tones"``: Luxapose's scheme. Lamp j blinks a square wave of its
  ``frequencies_hz[j]`` (duty 1/2: the chips (1, ``off_level``) of half a period each)
  with a seeded random phase. An ``off_level`` of 1/2 keeps every row of the face
  above the photo decoder's mask level (35 % of the bright level), so the face's mask,
  and its centre, is the whole face whatever the stripes' phase: with a fully dark
  stripe at its top or bottom the mask of a square face ends at the last lit stripe,
  up to half a period short (``positioning.vlc.photo``).
- ``"manchester"``: the lamp repeats the Manchester packet of its broadcast code
  (``LampMap.broadcast_codes``) with the given ``ManchesterPacket``; the photo decoder
  needs chips of several rows (``docs/tones_eval.py``: 4) and a face that shows a
  whole packet (n_chips x chip rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drive_sim.camera import exposure as ex
from drive_sim.camera.render import CameraRenderer
from drive_sim.world.trajectory import ConstantTurn, Trajectory
from drive_sim.world.vlc import ChipWaveform
from positioning import geometry
from positioning.camera import CameraIntrinsics, RigCamera
from positioning.lamps import LampMap
from positioning.vlc.packet import ManchesterPacket

STILL_STREAM = 0x57111  # second seed word of the lamps' phases (apart from every other draw)


def look_up(position_m) -> np.ndarray:
    """``world_from_camera`` (4, 4) of a camera at ``position_m`` [m] lying face up:
    optical axis world +Z, image x along world X, image y along world Y."""
    return geometry.transform(np.eye(3), np.asarray(position_m, dtype=float))


def still_camera(name: str, intrinsics: CameraIntrinsics, world_from_camera: np.ndarray,
                 velocity_mps: float = 0.0) -> tuple[RigCamera, Trajectory]:
    """The renderer's camera and trajectory for a still: the vehicle frame is the world
    frame at t = 0 (moving along world +Y at ``velocity_mps`` [m/s] when given), so
    ``vehicle_from_camera`` = ``world_from_camera`` (4, 4) at t = 0."""
    return RigCamera(name, intrinsics, np.asarray(world_from_camera, dtype=float)), ConstantTurn(speed_mps=velocity_mps)


def waveforms(lamps: LampMap, scheme: str, seed: int, off_level: float = 0.5,
              packet: ManchesterPacket | None = None) -> dict[int, ChipWaveform]:
    """Lamp id -> waveform (module docstring); phases uniform over a period from
    ``default_rng([seed, STILL_STREAM])``."""
    rng = np.random.default_rng([int(seed), STILL_STREAM])
    if scheme == "tones":
        if lamps.frequencies_hz is None:
            raise ValueError("scheme 'tones' needs the lamps' frequencies_hz")
        half = 0.5 / lamps.frequencies_hz
        t0 = rng.uniform(0.0, 2.0 * half)
        return {int(i): ChipWaveform(np.array([1.0, off_level]), half[k], t0[k]) for k, i in enumerate(lamps.ids)}
    if scheme == "manchester":
        packet = packet or ManchesterPacket()
        codes = lamps.broadcast_codes(packet.id_bits)
        t0 = rng.uniform(0.0, packet.period_s, len(lamps))
        return {int(i): ChipWaveform(np.where(packet.chips(int(codes[k])) == 1, 1.0, packet.off_level), packet.chip_s,
                                     t0[k]) for k, i in enumerate(lamps.ids)}
    raise ValueError(f"unknown scheme {scheme!r} (have tones, manchester)")


@dataclass(frozen=True)
class Still:
    """A rendered still and its truth.

    image : array, shape (H, W), uint8 -- the photo as the sensor stores it (rows = lines)
    world_from_camera : array, shape (4, 4) -- the camera's pose at t_frame_s (row 0's
        exposure start)
    truth_px : lamp id -> (u, v) where the lens puts the lamp's centre [px] (row 0 seen
        at the middle of its exposure, rolling shutter included: ``render.visible_truth``)
    """

    image: np.ndarray
    world_from_camera: np.ndarray
    truth_px: dict[int, tuple[float, float]]


def render_still(intrinsics: CameraIntrinsics, world_from_camera: np.ndarray, lamps: LampMap, scheme: str,
                 seed: int = 0, velocity_mps: float = 0.0, effects: dict | None = None, off_level: float = 0.5,
                 packet: ManchesterPacket | None = None, t_frame_s: float = 0.0) -> Still:
    """One photo by the fast renderer (``CameraRenderer``) with the camera's own
    exposure model: physical sensor noise, area coverage, a 0.5 px lens blur unless
    ``effects`` (``ExposureModel`` fields) says otherwise.

    intrinsics : the camera (its distortion is rendered; rows are its lines)
    world_from_camera : array, shape (4, 4), its pose at t = 0 [m]
    velocity_mps : speed along world +Y [m/s] (0: a still camera)
    """
    from drive_sim.camera.render import visible_truth

    fields = dict(iso=intrinsics.iso, f_number=intrinsics.f_number, gamma=intrinsics.gamma,
                  exposure_s=intrinsics.exposure_s, coverage="area", psf_sigma_px=0.5, noise="sensor",
                  background_luminance_cd_m2=1.0, seed=int(seed))
    fields.update(effects or {})
    model = ex.ExposureModel(**fields)
    camera, trajectory = still_camera("still", intrinsics, world_from_camera, velocity_mps)
    image = CameraRenderer(camera, model, lamps).render(trajectory, t_frame_s, 0,
                                                        waveforms(lamps, scheme, seed, off_level, packet))
    truth = {t.lamp_id: t.centre_px for t in visible_truth(None, camera, trajectory, t_frame_s, lamps)}
    return Still(image, trajectory.world_from_vehicle(np.array([t_frame_s]))[0] @ camera.vehicle_from_camera, truth)

