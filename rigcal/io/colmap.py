"""COLMAP outputs: ``rig_config.json`` and write-back into an existing sparse model.

In COLMAP's rig model the rig frame is the reference camera's frame, so a
sensor's pose is ``cam_from_rig = inverse(world_from_cam) · world_from_ref``.
``rig_config.json`` writes its rotation as a quaternion ``[w, x, y, z]``;
pycolmap's ``Rotation3d`` takes ``[x, y, z, w]``. No pycolmap function writes
this JSON, so it is written here and checked with ``pycolmap.read_rig_config``.
"""

from __future__ import annotations

import contextlib
import json
import mmap
import os
import shutil
import struct
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import poses
from ..errors import InputError
from ..rig import Rig
from .atomic import write_text

MODEL_FILES = ("cameras", "images", "points3D", "rigs", "frames")


def rig_config(rig: Rig) -> list[dict]:
    """The ``rig_config.json`` document: one rig, the reference first."""
    cameras = [{"image_prefix": f"{rig.reference}/", "ref_sensor": True}]
    for name in rig.names:
        if name == rig.reference:
            continue
        cam_from_rig = rig.cam_from_rig(name)
        cameras.append(
            {
                "image_prefix": f"{name}/",
                "cam_from_rig_rotation": [float(x) for x in poses.quat_wxyz_from_matrix(cam_from_rig[:3, :3])],
                "cam_from_rig_translation": [float(x) for x in cam_from_rig[:3, 3]],
            }
        )
    return [{"cameras": cameras}]


def write_rig_config(path: str | Path, rig: Rig) -> Path:
    return write_text(path, rig_config_text(rig))


def rig_config_text(rig: Rig) -> str:
    """``rig_config.json`` as strict JSON (a pose that is not finite is an error, not a NaN in the file)."""
    return json.dumps(rig_config(rig), indent=2, allow_nan=False) + "\n"


def rigid3d(a_from_b: np.ndarray):
    """pycolmap ``Rigid3d`` of a 4×4 pose (pycolmap rejects 4×4 input, takes 3×4)."""
    import pycolmap

    return pycolmap.Rigid3d(np.ascontiguousarray(a_from_b[:3, :]))


def pose_of_rigid3d(rigid) -> np.ndarray:
    m = np.eye(4)
    m[:3, :] = np.asarray(rigid.matrix())
    return m


def _camera_ids_by_name(reconstruction, path: Path, names: list[str]) -> dict[str, int]:
    """Map rigcal camera names to COLMAP camera ids through the image prefix ``<name>/``, matched as
    pycolmap's rig configuration matches it (a name may hold slashes, as MCAP frame ids do; the longest
    matching name wins)."""
    by_length = sorted(names, key=len, reverse=True)
    found: dict[str, int] = {}
    for image in reconstruction.images.values():
        prefix = next((n for n in by_length if image.name.startswith(f"{n}/")), None)
        if prefix is not None:
            previous = found.setdefault(prefix, image.camera_id)
            if previous != image.camera_id:
                raise InputError(
                    f"images under '{prefix}/' belong to several COLMAP cameras ({previous}, {image.camera_id})",
                    file=path,
                    camera=prefix,
                    field="images",
                )
    return found


@dataclass
class ColmapModel:
    """A COLMAP sparse model as read (:func:`read_colmap_model`)."""

    model_dir: Path
    reconstruction: Any  # pycolmap.Reconstruction


def read_colmap_model(model_dir: str | Path) -> ColmapModel:
    """The sparse model in ``model_dir``; one-line :class:`InputError` if there is none."""
    import pycolmap

    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise InputError("COLMAP model directory not found", file=model_dir)
    _check_sized_records(model_dir)
    try:
        reconstruction = pycolmap.Reconstruction(str(model_dir))
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError
        raise InputError(f"cannot be read as a COLMAP sparse model ({exc})", file=model_dir) from None
    _check_read_whole(model_dir, reconstruction)
    return ColmapModel(model_dir, reconstruction)


def _check_read_whole(model_dir: Path, reconstruction) -> None:
    """A binary file cut short is an InputError: pycolmap reads past its end without a word and fills the rest
    with whatever it finds (a cameras.bin, points3D.bin, rigs.bin or frames.bin cut at any of 151 of 526 places
    was read "whole"), and the update would then write that back as the model. What pycolmap read, written
    again, must take as many bytes as each file has (a record is the same size whatever its values; a sound
    model, also one from before rigs and frames, writes back to its own sizes). Not checked where the copy
    cannot be made whole (too little room in the temporary directory, where pycolmap's writer too would cut it
    short without a word and a sound model be blamed): the model is then read as before."""
    files = {p.name: p.stat().st_size for p in model_dir.iterdir() if p.is_file() and p.suffix == ".bin" and p.stem in MODEL_FILES}
    if not files:
        return
    try:
        if shutil.disk_usage(tempfile.gettempdir()).free < 2 * sum(files.values()) + (1 << 20):
            return
        with tempfile.TemporaryDirectory(prefix="rigcal-colmap-") as copy:
            reconstruction.write_binary(copy)
            _check_sized_records(Path(copy))  # the copy itself cut short: nothing can be said of the model
            again = {name: (Path(copy) / name).stat().st_size for name in files if (Path(copy) / name).is_file()}
    except (OSError, InputError):
        return
    for name, size in files.items():
        if name in again and again[name] != size:
            raise InputError(f"is truncated or damaged (pycolmap read {again[name]} bytes' worth from its {size}): not read",
                             file=model_dir / name)


_IMAGE_HEAD = struct.Struct("<I4d3dI")  # image_id, qvec (w, x, y, z), tvec, camera_id; then the name, NUL-terminated
_POINT2D_BYTES = 24  # x, y (double), point3D_id (uint64)
_POINT3D_HEAD = struct.Struct("<Q3d3BdQ")  # point3D_id, xyz, rgb, error, track length; then (image_id, point2D_idx) each
_TRACK_ELEMENT_BYTES = 8


def _image_end(data, pos: int) -> int | None:
    """Where the ``images.bin`` record at ``pos`` ends (None: cut short)."""
    name_end = data.find(b"\0", pos + _IMAGE_HEAD.size) if pos + _IMAGE_HEAD.size <= len(data) else -1
    if name_end < 0 or name_end + 9 > len(data):
        return None
    (points,) = struct.unpack_from("<Q", data, name_end + 1)
    return name_end + 9 + points * _POINT2D_BYTES


def _point3d_end(data, pos: int) -> int | None:
    """Where the ``points3D.bin`` record at ``pos`` ends (None: cut short)."""
    if pos + _POINT3D_HEAD.size > len(data):
        return None
    length = _POINT3D_HEAD.unpack_from(data, pos)[-1]
    return pos + _POINT3D_HEAD.size + length * _TRACK_ELEMENT_BYTES


def _check_records(path: Path, what: str, record_end) -> None:
    """A truncated or damaged file of records whose sizes the records say (``images.bin``, ``points3D.bin``) is an
    InputError before pycolmap reads it: with a count or a length cut short, pycolmap's reader ran on with memory
    growing until it was killed (images.bin cut inside an image's name, 5 runs in 6; points3D.bin cut inside its
    count, every time)."""
    if not path.is_file():
        return
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if path.stat().st_size else contextlib.nullcontext(b"") as data:
        size = len(data)

        def damaged(why: str) -> InputError:
            return InputError(f"is truncated or damaged ({why}, {size} bytes): not read", file=path)

        if size < 8:
            raise damaged(f"no {what} count")
        (count,) = struct.unpack_from("<Q", data, 0)
        pos = 8
        for k in range(count):
            end = record_end(data, pos)
            if end is None or end > size:
                raise damaged(f"{what} {k + 1} of {count} cut short")
            pos = end
        if pos != size:
            raise damaged(f"{size - pos} bytes after its {count} {what}s")


def _check_sized_records(model_dir: Path) -> None:
    """``images.bin`` and ``points3D.bin`` of ``model_dir`` by :func:`_check_records`."""
    _check_records(model_dir / "images.bin", "image", _image_end)
    _check_records(model_dir / "points3D.bin", "point", _point3d_end)


@dataclass
class ColmapUpdate:
    """A model with the rig's sensor poses set in memory, not yet written (:func:`plan_colmap_update`)."""

    model: ColmapModel
    sensors: dict[str, dict]  # camera name -> {"rig_id", "camera_id", "reference"}: set
    left: dict[str, str] = field(default_factory=dict)  # camera name -> why its pose in the model is not set
    unknown: dict[int, int] = field(default_factory=dict)  # COLMAP camera id -> rig id: sensors no rigcal camera names

    def notes(self) -> list[tuple[str, tuple[str, ...]]]:
        """What a person must know about the sensors the update leaves as they were: one line each, with the
        cameras it names."""
        lines = [(f"camera '{n}' not updated in the COLMAP model: {why}", (n,)) for n, why in self.left.items()]
        if self.unknown:
            ids = ", ".join(f"{c} (rig {r})" for c, r in self.unknown.items())
            lines.append((f"COLMAP sensor(s) {ids} match no calibrated camera's image prefix: their poses in the model are left "
                          "as they were", ()))
        return lines


def plan_colmap_update(model: str | Path | ColmapModel, rig: Rig, uncalibrated: Iterable[str] = ()) -> ColmapUpdate:
    """Set every calibrated camera's ``sensor_from_rig`` in the model's rigs, in memory (the model is read
    first unless it already was).

    Cameras are matched by image name prefix ``<camera name>/``. A camera in
    ``uncalibrated`` (one rigcal reported and left unchanged) keeps the pose
    the model has for it, and so does every sensor of a rig whose reference
    sensor is such a camera: a pose relative to it would be no better than
    that camera. What is left as it was, and why, is in the update's
    :meth:`ColmapUpdate.notes`. Everything that can be wrong with the model
    is found here, before anything is written.
    """
    model = model if isinstance(model, ColmapModel) else read_colmap_model(model)
    model_dir, reconstruction = model.model_dir, model.reconstruction
    ids = _camera_ids_by_name(reconstruction, model_dir, rig.names)
    if not ids:
        raise InputError(
            f"no image names start with a camera prefix ({', '.join(n + '/' for n in rig.names)})", file=model_dir
        )
    uncalibrated = set(uncalibrated)
    name_of = {c: n for n, c in ids.items()}
    changed, left, unknown, in_rigs = {}, {}, {}, set()
    for rig_id, colmap_rig in reconstruction.rigs.items():
        ref_name = name_of.get(colmap_rig.ref_sensor_id.id)
        sensors = [(s, name_of.get(s.id)) for s in colmap_rig.non_ref_sensors]
        if ref_name is None and not any(n for _, n in sensors):
            continue  # a rig of cameras rigcal does not know
        in_rigs.update(n for n in [ref_name, *(n for _, n in sensors)] if n)
        for sensor, name in sensors:
            if name is None:
                unknown[int(sensor.id)] = int(rig_id)
            elif ref_name is None:
                left[name] = (f"the reference sensor of its COLMAP rig {rig_id} (camera {colmap_rig.ref_sensor_id.id}) matches no "
                              "calibrated camera's image prefix; its pose there is left as it was")
            elif ref_name in uncalibrated:
                left[name] = (f"the reference sensor of its COLMAP rig {rig_id} is camera '{ref_name}', which rigcal could not "
                              "calibrate; its pose there is left as it was")
            elif name in uncalibrated:
                left[name] = "rigcal could not calibrate it; its pose there is left as it was"
            else:
                cam_from_rig = poses.cam_from_rig(rig.world_from_camera[name], rig.world_from_camera[ref_name])
                colmap_rig.set_sensor_from_rig(sensor, rigid3d(cam_from_rig))
                changed[name] = {"rig_id": int(rig_id), "camera_id": int(sensor.id), "reference": ref_name}
    references = {c["reference"] for c in changed.values()}  # reference sensors of the rigs set: identity, nothing to set
    for name in rig.names:
        if name in changed or name in left or name in uncalibrated or name in references:
            continue
        if name not in ids:
            left[name] = f"no image of the model starts with '{name}/'"
        elif name in in_rigs:  # (pycolmap gives a camera of a model without rigs a rig of its own)
            left[name] = "its COLMAP rig holds no other calibrated camera: there is no pose relative to one to set"
        else:
            left[name] = "it is in no rig of the model"
    _check_writable(model_dir)
    if not changed:
        by_why: dict[str, list[str]] = {}
        for n, w in left.items():
            by_why.setdefault(w, []).append(n)
        why = "; ".join(f"{', '.join(ns)}: {w}" for w, ns in by_why.items()) or "no rig in the model holds two of the calibrated cameras"
        raise InputError(f"no sensor pose in the model can be updated ({why})", file=model_dir, field="rigs")
    return ColmapUpdate(model, changed, left, unknown)


def _check_writable(model_dir: Path) -> None:
    """The model's directory takes new files (what the backup and the update need), tried, not guessed."""
    try:
        with tempfile.TemporaryFile(dir=model_dir):
            pass
    except OSError as exc:
        raise InputError(f"cannot be written ({exc.strerror or exc}); it was not changed", file=model_dir) from None


def apply_colmap_update(update: ColmapUpdate, backup_root: str | Path | None = None) -> dict:
    """Write a planned update: the original model files are copied to ``backup_root/backup-<time>/``
    (default: inside the model directory) before the new model replaces them file by file.
    Returns what was changed."""
    model_dir = update.model.model_dir
    originals = [p for p in model_dir.iterdir() if p.is_file() and p.stem in MODEL_FILES]
    # pycolmap's writer does not report a full disk (it leaves the files cut short): room for the backup and a
    # new copy is made sure of first, and the new images.bin and points3D.bin checked before they replace the old ones.
    needed = 2 * sum(p.stat().st_size for p in originals) + (1 << 20)
    for where in {model_dir, Path(backup_root or model_dir)}:
        free = shutil.disk_usage(where if where.exists() else where.parent).free
        if free < needed:
            raise InputError(f"not enough free space to back up and rewrite the model ({free >> 20} MB free, "
                             f"{needed >> 20} MB needed); it was not changed", file=where)
    backup = None
    try:
        backup = _new_backup_dir(Path(backup_root or model_dir))
        for p in originals:
            shutil.copy2(p, backup / p.name)
    except OSError as exc:
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
        raise InputError(f"could not be backed up ({exc.strerror or exc}); it was not changed", file=model_dir) from None
    staging = None
    try:
        staging = Path(tempfile.mkdtemp(prefix=".rigcal-", dir=model_dir))
        # Each format the model is kept in: a directory holding both must not end up with two different models.
        if any(p.suffix == ".txt" for p in originals):
            update.model.reconstruction.write_text(str(staging))
        if any(p.suffix == ".bin" for p in originals) or not originals:
            update.model.reconstruction.write_binary(str(staging))
        _check_sized_records(staging)
        _check_staged_sizes(staging, originals)
        for p in staging.iterdir():
            os.replace(p, model_dir / p.name)
    except (OSError, InputError) as exc:
        for p in originals:  # some files may be new already: the model as it was, from the backup
            with contextlib.suppress(OSError):
                shutil.copy2(backup / p.name, p)
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise InputError(f"could not be updated ({why}); its files were restored from {backup}", file=model_dir) from None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    return {"backup": str(backup), "sensors": update.sensors, "left": update.left, "unknown": update.unknown}


def _check_staged_sizes(staging: Path, originals: list[Path]) -> None:
    """The update changes values, not the number of records: every staged binary file but rigs.bin (a sensor
    given its first pose grows it) has its original's size, else it was cut short (a full disk)."""
    for p in originals:
        staged = staging / p.name
        if p.suffix == ".bin" and p.stem != "rigs" and staged.is_file() and staged.stat().st_size != p.stat().st_size:
            raise InputError(f"rewritten, came out {staged.stat().st_size} bytes against {p.stat().st_size} (a full disk?)", file=p)


def _new_backup_dir(root: Path) -> Path:
    """A new ``backup-<time>`` directory under ``root`` (``-2``, ``-3``... after it when one from the same second exists):
    an earlier backup is never written into."""
    stamp = time.strftime("backup-%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=True)
    for k in range(1, 1000):
        backup = root / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            backup.mkdir()
            return backup
        except FileExistsError:
            continue
    raise InputError("has 999 backups from this second already", file=root)


def update_colmap_model(model_dir: str | Path, rig: Rig, backup_root: str | Path | None = None, uncalibrated: Iterable[str] = ()) -> dict:
    """Set every calibrated camera's ``sensor_from_rig`` in the model's rigs, backing the model up first
    (:func:`plan_colmap_update`, then :func:`apply_colmap_update`)."""
    return apply_colmap_update(plan_colmap_update(model_dir, rig, uncalibrated), backup_root)
