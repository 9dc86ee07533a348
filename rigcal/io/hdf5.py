"""The HDF5 depth file (``rigcal.depth`` version 1, see data_schemas/depth_hdf5.md).

The reader validates every dataset it uses and raises :class:`InputError`
naming the file, the camera and the dataset. Depth comes out in metres with
NaN for no data. Raw frames are read only when ``pooled_depth`` is missing.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .. import poses
from ..errors import InputError
from ..pooling import pool_confidence, pool_median
from ..rig import Dataset, DepthObservation, Intrinsics, Rig, Sensor, implausible_baseline, implausible_focal, natural_key, no_depth_warning
from .atomic import atomic_path

FORMAT = "depth"
VERSION = 1
UNIT_SCALE = {"meters": 1.0, "millimeters": 1e-3}
PLAUSIBLE_MEDIAN_DEPTH_M = (0.1, 50.0)  # a camera's median depth, metres: outside it the file's depth_units are wrong


def _h5_reason(exc: Exception) -> str:
    """HDF5's own words, without its stack: 'Unable to synchronously open object (component not found)'."""
    return str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__


def _number(value) -> float | None:
    """An attribute's value as one number, or None if it is not one (a string, an array)."""
    try:
        return float(np.asarray(value).item())
    except (TypeError, ValueError):
        return None


def _attr_str(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


class _CameraReader:
    """Reads one ``/cameras/<name>`` group, naming the dataset in every error."""

    def __init__(self, path: Path, name: str, group: h5py.Group, prefix: str = "") -> None:
        self.path, self.name, self.group, self.prefix = path, name, group, prefix  # prefix: the group's path in the camera
        self.at: str | None = None  # the dataset being read, for an error HDF5 itself raises

    def fail(self, field: str, message: str) -> InputError:
        return InputError(message, file=self.path, camera=self.name, field=self.prefix + field)

    def attr_int(self, key: str) -> int:
        if key not in self.group.attrs:
            raise self.fail(f"attribute '{key}'", "missing")
        value = self.group.attrs[key]
        number = _number(value)
        if number is None or not number.is_integer():
            raise self.fail(f"attribute '{key}'", f"expected an integer, got {value!r}")
        number = int(number)
        if number <= 0:
            raise self.fail(f"attribute '{key}'", f"must be positive, got {number}")
        return number

    def attr_length(self, key: str) -> float | None:
        """An optional positive length attribute (metres), or None."""
        if key not in self.group.attrs:
            return None
        value = self.group.attrs[key]
        number = _number(value)
        if number is None:
            raise self.fail(f"attribute '{key}'", f"expected a number, got {value!r}")
        if not (np.isfinite(number) and number > 0):
            raise self.fail(f"attribute '{key}'", f"must be a positive length in metres, got {number}")
        return number

    def load(self, ds: h5py.Dataset, field: str, dtype=None) -> np.ndarray:
        """The data of ``ds``; ``field`` names it if HDF5 fails to read it (a damaged chunk)."""
        self.at = field
        return np.asarray(ds[()], dtype=dtype)

    def dataset(self, key: str, shape: tuple | None = None, required: bool = True) -> h5py.Dataset | None:
        self.at = key
        if key not in self.group:
            if required:
                raise self.fail(key, "missing dataset")
            return None
        ds = self.group[key]
        if not isinstance(ds, h5py.Dataset):
            raise self.fail(key, "expected a dataset, found a group")
        if ds.dtype.kind not in "fiu":
            raise self.fail(key, f"expected numbers, found dtype {ds.dtype}")
        if shape is not None and (len(ds.shape) != len(shape) or any(
            want is not None and got != want for got, want in zip(ds.shape, shape)
        )):
            want = "×".join("N" if s is None else str(s) for s in shape)
            raise self.fail(key, f"expected shape ({want}), found {ds.shape}")
        return ds

    def _check_confidence(self, seen: np.ndarray, field: str) -> None:
        """The confidence of the pixels with depth is ZED's 0..100 (lower is more trustworthy): NaN, or a value outside
        it, dropped every pixel (all NaN on the reference: a run "OK" with every camera unconnected, and "sees no
        usable floor")."""
        bad = ~((seen >= 0) & (seen <= 100))  # NaN too
        if bad.any():
            raise self.fail(field, f"{int(bad.sum())} of the {seen.size} pixels with depth have a confidence that is NaN or "
                            f"outside ZED's 0..100 (lower is more trustworthy), e.g. {float(seen[bad][0]):g}")

    def _check_units(self, depth: np.ndarray, units: str, stated: bool) -> None:
        """Depth in other units than the file says (metres read as millimetres, or the reverse) ended in "no camera
        sees a usable floor": every pixel fell outside the working range. A median no room camera sees is an error."""
        sample = depth[::4, ::4]
        if not np.isfinite(sample).any():
            return
        median = float(np.nanmedian(sample))
        if not PLAUSIBLE_MEDIAN_DEPTH_M[0] <= median <= PLAUSIBLE_MEDIAN_DEPTH_M[1]:
            lo, hi = PLAUSIBLE_MEDIAN_DEPTH_M
            other = "millimeters" if median > hi else "meters"
            raise self.fail("attribute 'depth_units'", f"{units!r}{'' if stated else ' (the default)'} makes the median depth "
                            f"{median:.4g} m, which no depth camera in a room sees ({lo:g}–{hi:g} m): are the values in {other}?")

    def read(self) -> tuple[Sensor, DepthObservation, np.ndarray | None]:
        width, height = self.attr_int("width"), self.attr_int("height")
        units = _attr_str(self.group.attrs.get("depth_units", "meters"))
        if units not in UNIT_SCALE:
            raise self.fail("attribute 'depth_units'", f"unknown unit {units!r} (expected 'meters' or 'millimeters')")
        scale = UNIT_SCALE[units]

        k = self.load(self.dataset("intrinsics", (3, 3)), "intrinsics", float)
        if not np.all(np.isfinite(k)):
            raise self.fail("intrinsics", "contains NaN or infinity")
        if k[0, 0] <= 0 or k[1, 1] <= 0 or k[0, 2] <= 0 or k[1, 2] <= 0:
            raise self.fail("intrinsics", f"fx, fy, cx, cy must be positive, got {k[0,0]}, {k[1,1]}, {k[0,2]}, {k[1,2]}")
        if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 1e-9 * k[1, 1] or abs(k[0, 1]) > 1e-9 * k[0, 0]:  # no skew
            raise self.fail("intrinsics", f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
        if k[0, 2] >= width or k[1, 2] >= height:
            raise self.fail(
                "intrinsics", f"principal point ({k[0, 2]:g}, {k[1, 2]:g}) outside the {width}×{height} image (another resolution's intrinsics?)"
            )
        if why := implausible_focal(k[0, 0], k[1, 1], width, height):
            raise self.fail("intrinsics", why)
        intrinsics = Intrinsics.from_matrix(k, width, height)
        model = _attr_str(self.group.attrs["model"]) if "model" in self.group.attrs else None
        baseline = self.attr_length("baseline_m")
        if baseline is not None and (why := implausible_baseline(baseline)):
            raise self.fail("attribute 'baseline_m'", why)

        pooled = self.dataset("pooled_depth", (height, width), required=False)
        raw = self.group.get("raw_frames")
        frame_count, stamps = 0, None
        raw_depth = raw_conf = None
        if raw is not None:
            if not isinstance(raw, h5py.Group):
                raise self.fail("raw_frames", "expected a group (depth_map, confidence_map, timestamp_ns), found a dataset")
            raw_reader = _CameraReader(self.path, self.name, raw, prefix="raw_frames/")
            raw_depth = raw_reader.dataset("depth_map", (None, height, width))
            frame_count = raw_depth.shape[0]
            if frame_count == 0 and pooled is None:
                raise self.fail("raw_frames/depth_map", "holds no frames, and there is no pooled_depth")
            raw_conf = raw_reader.dataset("confidence_map", (frame_count, height, width), required=False)
            ts = raw_reader.dataset("timestamp_ns", (frame_count,), required=False)
            if ts is not None:
                stamps = self.load(ts, "raw_frames/timestamp_ns")
                if not np.all(np.isfinite(stamps)):
                    raise self.fail("raw_frames/timestamp_ns", "contains NaN or infinity")
                stamps = stamps.astype(np.int64)
        conf_ds = self.dataset("pooled_confidence", (height, width), required=False)

        if pooled is not None:
            depth = self.load(pooled, "pooled_depth", np.float32)
            confidence = None if conf_ds is None else self.load(conf_ds, "pooled_confidence", np.float32)
        elif raw_depth is not None:
            frames = self.load(raw_depth, "raw_frames/depth_map", np.float32)
            depth = pool_median(frames)
            if conf_ds is not None:
                confidence = self.load(conf_ds, "pooled_confidence", np.float32)
            elif raw_conf is not None:
                confidence = pool_confidence(self.load(raw_conf, "raw_frames/confidence_map"), frames)
            else:
                confidence = None
        else:
            raise self.fail("pooled_depth", "missing, and there are no raw_frames/depth_map to pool")

        depth = np.where(np.isfinite(depth) & (depth > 0), depth * np.float32(scale), np.float32(np.nan))
        self._check_units(depth, units, "depth_units" in self.group.attrs)
        if confidence is not None:
            self._check_confidence(confidence[np.isfinite(depth)], "pooled_confidence" if conf_ds is not None else "raw_frames/confidence_map")

        pose_ds = self.dataset("world_from_camera", (4, 4), required=False)
        world_from_camera = None
        if pose_ds is not None:
            world_from_camera = self.load(pose_ds, "world_from_camera", float)
            if not poses.is_rigid(world_from_camera, tol=1e-4):
                raise self.fail("world_from_camera", "is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
            far = poses.far_position(world_from_camera)
            if far:
                raise self.fail("world_from_camera", far)
            world_from_camera = poses.make_pose(poses.nearest_rotation(world_from_camera[:3, :3]), world_from_camera[:3, 3])

        sensor = Sensor(self.name, intrinsics, model=model, baseline_m=baseline)
        observation = DepthObservation(depth, confidence, frame_count, stamps)
        return sensor, observation, world_from_camera


def read_depth_file(path: str | Path, reference: str | None = None) -> Dataset:
    """Read a ``rigcal.depth`` HDF5 file into a :class:`Dataset`."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError("no such file", file=path) from None
    except OSError as exc:
        if "truncated file" in str(exc):
            raise InputError("is cut short (HDF5 finds the file shorter than it was written: a copy or a write that did "
                             "not finish?)", file=path) from None
        if isinstance(exc, BlockingIOError) or "unable to lock file" in str(exc).lower():  # ("sblock" is a truncated file)
            raise InputError("is locked by another process (a writer still has it open: close it, or set "
                             "HDF5_USE_FILE_LOCKING=FALSE to read it anyway)", file=path) from None
        raise InputError(f"cannot be opened as HDF5 ({exc.__class__.__name__})", file=path) from None
    with f:
        fmt = _attr_str(f.attrs.get("rigcal_format", FORMAT))
        if fmt != FORMAT:
            raise InputError(f"attribute rigcal_format is {fmt!r}, expected {FORMAT!r}", file=path)
        value = f.attrs.get("rigcal_version", VERSION)
        version = _number(value)
        if version is None or not version.is_integer():
            raise InputError(f"attribute rigcal_version must be an integer, got {value!r}", file=path)
        version = int(version)
        if version < 1:  # versions count from 1: 0 or -3 is no rigcal file's
            raise InputError(f"attribute rigcal_version must be 1 or more, got {value!r}", file=path)
        if version > VERSION:
            raise InputError(f"rigcal_version {version} is newer than this rigcal understands ({VERSION})", file=path)
        cams = f.get("cameras")
        if not isinstance(cams, h5py.Group) or len(cams) == 0:
            raise InputError("no /cameras/<name> groups found", file=path, field="/cameras")
        sensors, observations, initial = {}, {}, {}
        for name in sorted(cams, key=natural_key):  # cam2 before cam10, as the MCAP reader orders them
            try:
                group = cams[name]
            except (KeyError, OSError) as exc:  # a dangling soft or external link
                raise InputError(f"cannot be opened ({_h5_reason(exc)})", file=path, camera=name) from None
            if not isinstance(group, h5py.Group):
                raise InputError("expected a group per camera", file=path, camera=name)
            reader = _CameraReader(path, name, group)
            try:
                sensor, obs, pose = reader.read()
            except (KeyError, OSError) as exc:  # a dangling link, a damaged chunk
                raise InputError(f"cannot be read ({_h5_reason(exc)})", file=path, camera=name, field=reader.at) from None
            sensors[name], observations[name] = sensor, obs
            initial[name] = pose
    ref = reference or next(iter(sensors))
    if ref not in sensors:
        raise InputError(f"unknown reference camera (cameras: {', '.join(sensors)})", file=path, camera=ref)
    world_from_camera = {n: (np.eye(4) if p is None else p) for n, p in initial.items()}
    rig = Rig(sensors, world_from_camera, ref)
    warnings = [no_depth_warning(n, "pooled_depth") for n, obs in observations.items() if not obs.valid.any()]
    return Dataset(rig, observations, path, {n: p is not None for n, p in initial.items()}, warnings)


def write_depth_file(
    path: str | Path,
    rig: Rig,
    observations: dict[str, DepthObservation],
    raw_frames: dict[str, dict[str, np.ndarray]] | None = None,
    *,
    depth_units: str = "meters",
    write_pooled: bool = True,
    write_poses: bool = True,
) -> Path:
    """Write a ``rigcal.depth`` file atomically.

    ``raw_frames[name]`` may hold ``depth_map`` (N,H,W metres), ``confidence_map``
    and ``timestamp_ns``. ``write_pooled=False`` leaves only the raw frames,
    which readers must pool themselves.
    """
    scale = 1.0 / UNIT_SCALE[depth_units]
    raw_frames = raw_frames or {}

    def to_file_units(depth: np.ndarray) -> np.ndarray:
        out = np.where(np.isfinite(depth), depth * scale, 0.0)
        return out.astype(np.float32)

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["rigcal_format"] = FORMAT
            f.attrs["rigcal_version"] = VERSION
            cams = f.create_group("cameras")
            for name, sensor in rig.sensors.items():
                g = cams.create_group(name)
                intr = sensor.intrinsics
                g.attrs["width"], g.attrs["height"] = intr.width, intr.height
                g.attrs["depth_units"] = depth_units
                if sensor.model:
                    g.attrs["model"] = sensor.model
                if sensor.baseline_m:
                    g.attrs["baseline_m"] = sensor.baseline_m
                g.create_dataset("intrinsics", data=intr.matrix)
                obs = observations.get(name)
                if write_pooled and obs is not None:
                    g.create_dataset("pooled_depth", data=to_file_units(obs.depth))
                    if obs.confidence is not None:
                        g.create_dataset("pooled_confidence", data=obs.confidence.astype(np.float32))
                if write_poses:
                    g.create_dataset("world_from_camera", data=rig.world_from_camera[name])
                raw = raw_frames.get(name)
                if raw:
                    r = g.create_group("raw_frames")
                    n, h, w = raw["depth_map"].shape
                    # Uncompressed, one chunk per frame: noisy float maps do not compress
                    # (gzip saved ~20 % at several times the write and read cost).
                    r.create_dataset("depth_map", data=to_file_units(raw["depth_map"]), chunks=(1, h, w))
                    if "confidence_map" in raw:
                        r.create_dataset("confidence_map", data=raw["confidence_map"].astype(np.float32), chunks=(1, h, w))
                    if "timestamp_ns" in raw:
                        r.create_dataset("timestamp_ns", data=np.asarray(raw["timestamp_ns"], dtype=np.int64))
    return Path(path)
