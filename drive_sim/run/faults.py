"""Fault injection: what the scenario's ``[faults]`` table does to a drive.

Every fault acts on what the car *gets* (frames, labels, sensor readings, the map,
timestamps), never on the receiver's code; the receiver has to notice and survive:

- ``blind``: a camera (or "all") delivers black frames during [from_s, to_s) (a covered
  or failed lens);
- ``dead_lamps``: these lamps stay dark all drive (their waveform is 0);
- ``map_errors``: the receiver's lamp map has these entries off by ``offset_m`` (the
  world, and the renderer, keep the true positions);
- ``survey_std_m``: every entry of the receiver's lamp map off by a N(0, std) draw per
  axis (a surveyed map; stream ``STREAM_SURVEY``), on top of ``map_errors``;
- ``mount_error_deg`` / ``focal_error_fraction``: the rig the receiver believes it has
  (``receiver_rig``) mounts a camera at (pitch, yaw, roll) off by these angles, or gives
  it a focal length x (1 + fraction); the renderer keeps the true rig;
- ``wrong_id_fraction``: each detected blob gets a wrong lamp id with this probability
  (another lamp of the map, uniformly);
- ``speedometer``: no reading (``dropout``) or a reading frozen at its value when the
  fault starts (``stuck``) during [from_s, to_s);
- ``dropped_frames`` / ``drop_fraction``: frames the cameras never deliver (the receiver
  does not see them at all);
- ``timestamp_jitter_s``: the frame time handed to the receiver has a N(0, sigma) error
  (kept increasing); truth and metrics use the true time.

All random draws come from the scenario seed (streams ``STREAM_FAULTS``,
``STREAM_SURVEY``), so a faulty drive is as reproducible as a clean one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drive_sim.run.messages import Message
from drive_sim.world.scenario import Scenario
from positioning.camera import Rig, RigCamera
from positioning.lamps import LampMap
from positioning.records import Detection

STREAM_FAULTS = 2  # random stream of the faults (drive_sim.run.sensors uses 1)
# the survey's draws have a stream of their own (the map_error sweep's, which drew them
# before the key existed): a map is the same whatever other faults a drive has
STREAM_SURVEY = 7


def survey_offsets_m(lamps: LampMap, std_m: float, seed: int) -> np.ndarray:
    """Each lamp's map entry minus its true position, (N, 3) N(0, std_m) per axis [m],
    from ``default_rng([seed, STREAM_SURVEY])`` (zeros for std_m = 0)."""
    if std_m <= 0:
        return np.zeros((len(lamps), 3))
    return np.random.default_rng([seed, STREAM_SURVEY]).normal(0.0, std_m, size=(len(lamps), 3))


def believed_rig(scenario: Scenario, mount_deg: dict | None = None, offset_m: dict | None = None,
                 focal_fraction: dict | None = None) -> Rig:
    """The scenario's rig as a receiver believes it is mounted: camera name -> its
    (pitch, yaw, roll) off by ``mount_deg`` [deg] (the [camera] pose_deg convention:
    ``positioning.camera.RigCamera.mounted``), its offset off by ``offset_m`` [m], its focal
    length x (1 + ``focal_fraction``); cameras not named are the true ones."""
    mount_deg, offset_m, focal_fraction = mount_deg or {}, offset_m or {}, focal_fraction or {}
    cams, rig = [], scenario.rig_model()
    for entry, cam in zip(scenario.rig, rig.cameras):
        name = entry.name
        if name not in mount_deg and name not in offset_m and name not in focal_fraction:
            cams.append(cam)
            continue
        pose = np.array(entry.pose_deg if entry.pose_deg is not None else scenario.camera.pose_deg, dtype=float)
        offset = np.array(entry.offset_m, dtype=float)
        intr = cam.intrinsics
        if name in mount_deg:
            pose = pose + np.asarray(mount_deg[name], dtype=float)
        if name in offset_m:
            offset = offset + np.asarray(offset_m[name], dtype=float)
        if name in focal_fraction:
            scale = 1.0 + focal_fraction[name]
            intr = dataclasses.replace(intr, focal_length_px=tuple(f * scale for f in intr.focal_length_px))
        mounted = RigCamera.mounted(name, intr, tuple(offset), tuple(pose))
        cams.append(dataclasses.replace(cam, intrinsics=intr, vehicle_from_camera=mounted.vehicle_from_camera))
    return dataclasses.replace(rig, cameras=tuple(cams))


def _dark(times_s: np.ndarray) -> np.ndarray:
    return np.zeros(len(times_s))


class Faults:
    """The faults of one drive (``scenario.faults``), applied step by step."""

    def __init__(self, scenario: Scenario, lamps: LampMap):
        self.scenario = scenario
        self.config = f = scenario.faults
        self.rng = np.random.default_rng([scenario.seed, STREAM_FAULTS])
        n = scenario.drive.n_frames
        drop = np.zeros(n, dtype=bool)
        drop[[i for i in f.dropped_frames if i < n]] = True
        if f.drop_fraction > 0:
            drop |= self.rng.random(n) < f.drop_fraction
        self.dropped_mask = drop
        self.camera_names = [r.name for r in scenario.rig]
        self.lamp_ids = np.asarray(lamps.ids)
        self._held_speed: dict[int, float] = {}
        self._last_rx_t: float | None = None
        self._active: set[str] = set()
        self.counts = {"blind_frames": {name: 0 for name in self.camera_names}, "dropped_frames": 0,
                       "wrong_ids_injected": 0, "speedometer_faulty_frames": 0}
        self.survey_m = survey_offsets_m(lamps, f.survey_std_m, scenario.seed)
        if f.survey_std_m > 0:  # what the draws came to: per-axis RMS and the largest 3-D offset [m]
            self.counts["survey"] = {"std_m": f.survey_std_m, "rms_m": float(np.sqrt(np.mean(self.survey_m ** 2))),
                                     "max_m": float(np.linalg.norm(self.survey_m, axis=1).max())}
        if f.mount_error_deg:
            self.counts["mount_error_deg"] = {e.camera: list(e.deg) for e in f.mount_error_deg}
        if f.focal_error_fraction:
            self.counts["focal_error_fraction"] = {e.camera: e.fraction for e in f.focal_error_fraction}

    # --- what the world and the renderer get -----------------------------------------
    def waveforms(self) -> dict | None:
        """Lamp id -> waveform for the renderer: the dead lamps stay dark."""
        return {int(i): _dark for i in self.config.dead_lamps} or None

    def receiver_lamps(self, lamps: LampMap) -> LampMap:
        """The lamp map the receiver is given: the true one with the survey's draws
        (``survey_std_m``) and ``map_errors`` applied."""
        if not self.config.map_errors and self.config.survey_std_m <= 0:
            return lamps
        pos = np.array(lamps.positions_m, dtype=float) + self.survey_m
        for m in self.config.map_errors:
            pos[lamps.index_of([m.id])[0]] += m.offset_m
        return dataclasses.replace(lamps, positions_m=pos)

    def receiver_rig(self, rig: Rig) -> Rig:
        """The rig the receiver believes it has: the true one (``rig``) with
        ``mount_error_deg`` and ``focal_error_fraction`` applied (``believed_rig``)."""
        f = self.config
        if not f.mount_error_deg and not f.focal_error_fraction:
            return rig
        return believed_rig(self.scenario, mount_deg={e.camera: e.deg for e in f.mount_error_deg},
                            focal_fraction={e.camera: e.fraction for e in f.focal_error_fraction})

    # --- per frame ---------------------------------------------------------------------
    def dropped(self, k: int) -> bool:
        return bool(self.dropped_mask[k]) if k < len(self.dropped_mask) else False

    def blind_cameras(self, t_s: float) -> set[str]:
        out = set()
        for b in self.config.blind:
            if b.from_s <= t_s < b.to_s:
                out |= set(self.camera_names) if b.camera == "all" else {b.camera}
        return out

    def relabel(self, detections: list[Detection]) -> list[Detection]:
        """Each detection gets a wrong lamp id with probability ``wrong_id_fraction``."""
        p = self.config.wrong_id_fraction
        if p <= 0 or len(self.lamp_ids) < 2:
            return detections
        out = []
        for d in detections:
            if self.rng.random() < p:
                others = self.lamp_ids[self.lamp_ids != d.lamp_id]
                d = Detection(d.camera, int(self.rng.choice(others)), d.pixel)
                self.counts["wrong_ids_injected"] += 1
            out.append(d)
        return out

    def wrap_ids(self, identifier):
        """The identifier the receiver is handed: ``identifier`` itself, or with
        ``wrong_id_fraction`` one whose detections pass through ``relabel``."""
        return identifier if self.config.wrong_id_fraction <= 0 else _Relabelled(identifier, self)

    def _speedometer_fault(self, t_s: float):
        """(index, SpeedometerFault) active at ``t_s``, or None."""
        return next(((k, f) for k, f in enumerate(self.config.speedometer) if f.from_s <= t_s < f.to_s), None)

    def speedometer_faulty(self, t_s: float) -> bool:
        return self._speedometer_fault(t_s) is not None

    def speedometer(self, t_s: float, reading: float) -> float | None:
        """The reading the car gets at ``t_s`` [m/s]: None during a dropout, the value at
        the fault's start while stuck."""
        active = self._speedometer_fault(t_s)
        if active is None:
            return reading
        k, f = active
        self.counts["speedometer_faulty_frames"] += 1
        return None if f.mode == "dropout" else self._held_speed.setdefault(k, reading)

    def receiver_time(self, t_s: float) -> float:
        """The frame time the receiver is given: t_s + N(0, jitter), kept increasing."""
        sigma = self.config.timestamp_jitter_s
        if sigma <= 0:
            return t_s
        t = t_s + float(self.rng.normal(0.0, sigma))
        if self._last_rx_t is not None:
            t = max(t, self._last_rx_t + 1e-6)
        self._last_rx_t = t
        return t

    def events(self, k: int, t_s: float, blind: set[str]) -> list[Message]:
        """Log lines for faults that start (WARN) or stop (INFO) at this frame."""
        now = {f"{name} blind" for name in blind}
        if self.speedometer_faulty(t_s):
            now.add("speedometer fault")
        if self.dropped(k):
            now.add("frame dropped")
        out = [Message.warn(f"frame {k}: fault starts: {x} (t = {t_s:.2f} s)") for x in sorted(now - self._active)]
        out += [Message.info(f"frame {k}: fault ends: {x} (t = {t_s:.2f} s)") for x in sorted(self._active - now)]
        self._active = now
        return out


class _Relabelled:
    """An identifier whose every detection may get a wrong lamp id (``Faults.relabel``)."""

    def __init__(self, inner, faults: Faults):
        self.inner, self.faults = inner, faults

    @property
    def counts(self) -> dict:
        return self.inner.counts

    def identify(self, *args, **kwargs):
        detections, report = self.inner.identify(*args, **kwargs)
        return self.faults.relabel(detections), report
