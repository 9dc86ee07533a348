"""Depth and confidence pixels: ``32FC1`` (metres) and ``16UC1`` (millimetres, 0 = no data).

Decoding (:func:`depth_array`, :func:`confidence_array`) gives float32 metres with
NaN for "no data" (0, NaN and ±inf); :func:`image_bytes` is the inverse, for writing.
"""

from __future__ import annotations

import numpy as np

from .messages import Image

DEPTH_SCALE = {"32FC1": 1.0, "16UC1": 1e-3}  # encoding -> metres per unit
BYTES_PER_PIXEL = {"32FC1": 4, "16UC1": 2}


def depth_array(img: Image, clean: bool = True) -> np.ndarray:
    """Depth in metres (float32, NaN = no data) of a 32FC1 / 16UC1 image; ValueError if malformed.

    ``clean=False`` (for pooling, which masks 0, NaN and ±inf itself) returns a
    read-only view of a little-endian 32FC1 image without copying it.
    """
    bpp = BYTES_PER_PIXEL[img.encoding]
    if img.width <= 0 or img.height <= 0:
        raise ValueError(f"image size is {img.width}×{img.height}")
    step = img.step or img.width * bpp
    if step < img.width * bpp:
        raise ValueError(f"step {step} is less than width × {bpp} = {img.width * bpp}")
    if len(img.data) < step * (img.height - 1) + img.width * bpp:
        raise ValueError(f"data has {len(img.data)} bytes, expected step × height = {step * img.height}")
    dtype = np.dtype("<f4" if bpp == 4 else "<u2")
    if img.bigendian:
        dtype = dtype.newbyteorder(">")
    raw = np.ndarray((img.height, img.width), dtype=dtype, buffer=img.data, strides=(step, bpp))
    if img.encoding == "16UC1":
        out = raw.astype(np.float32)
        out *= np.float32(DEPTH_SCALE["16UC1"])
        out[raw == 0] = np.nan
        return out
    if not clean:
        return raw if raw.dtype == np.float32 else raw.astype(np.float32)
    return np.where((raw > 0) & (raw < np.inf), raw, np.float32(np.nan)).astype(np.float32, copy=False)


def confidence_array(img: Image) -> np.ndarray:
    """Confidence map (float32) of a 32FC1 image; ValueError if malformed."""
    if img.encoding != "32FC1":
        raise ValueError(f"confidence encoding is {img.encoding}, expected 32FC1")
    step = img.step or img.width * 4
    if len(img.data) < step * (img.height - 1) + img.width * 4 or step < img.width * 4:
        raise ValueError(f"data has {len(img.data)} bytes, expected step × height = {step * img.height}")
    dtype = np.dtype(">f4" if img.bigendian else "<f4")
    return np.ndarray((img.height, img.width), dtype=dtype, buffer=img.data, strides=(step, 4)).astype(np.float32)


def image_bytes(depth: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """(data, step) of a depth map in metres (NaN = no data) as 32FC1 or 16UC1 (mm, 0 = no data); 32FC1 also for confidence."""
    h, w = depth.shape
    if encoding == "32FC1":
        return np.ascontiguousarray(depth, dtype="<f4").tobytes(), BYTES_PER_PIXEL["32FC1"] * w
    if encoding == "16UC1":
        mm = np.where(np.isfinite(depth) & (depth > 0), np.rint(depth * (1.0 / DEPTH_SCALE["16UC1"])), 0.0)
        return np.clip(mm, 0, 65535).astype("<u2").tobytes(), BYTES_PER_PIXEL["16UC1"] * w
    raise ValueError(f"unknown depth encoding {encoding!r} (32FC1 or 16UC1)")
