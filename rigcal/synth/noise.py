"""ZED-like stereo noise on exact depth: disparity noise and bias, flying pixels, drop-outs, confidence.

Everything happens in disparity ``d = f·b/z``: white per-frame noise of
``disparity_sigma_px`` (so ``σ_z ≈ z²·σ_d/(f·b)``) plus a smooth per-camera
bias field that is identical in every frame, so pooling cannot remove it.
Pixels in a thin band around depth discontinuities sometimes take a depth
between foreground and background (flying pixels). Drop-outs come in random
blobs (mostly static, partly flickering), at grazing incidence and outside
the working range. Confidence follows the ZED convention: 1..100, LOWER is
more trustworthy (100 where there is no depth).

Pixel figures are HD720 pixels (1280 wide). At other widths they scale by
``width / 1280``, so the metric depth noise does not depend on the rendered
resolution: a small test image behaves like a resized HD720 depth stream.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from statistics import NormalDist

import numpy as np

from .raycast import Hit


@dataclass(frozen=True)
class NoiseModel:
    disparity_sigma_px: float = 0.15  # white noise per frame (HD720 px)
    bias_amplitude_px: float = 0.04  # max |bias| of the static smooth field (HD720 px, ±25 % per camera)
    flying_probability: float = 0.3  # per frame, for pixels in the edge band
    edge_jump: float = 0.03  # relative depth jump across surfaces that makes an edge
    blob_fraction: float = 0.025  # share of pixels lost in blobs per frame
    grazing_cos_drop: float = 0.10  # |cos incidence| below which depth is always lost
    grazing_cos_soft: float = 0.20  # ... and lost with rising probability below this
    min_range_m: float = 0.3
    max_range_m: float = 15.0
    bias_affine: bool = True  # keep the bias field's affine part a + b·u + c·v, which maps every plane to a plane

    def to_json(self) -> dict:
        return asdict(self)


NOISE_MODELS = {
    "realistic": NoiseModel(),
    # The realistic model without its static bias field: separates what the bias
    # costs (no rigid registration can remove it) from the rest of the noise.
    "unbiased": NoiseModel(bias_amplitude_px=0.0),
    # ... and with only the part of it that bends planes: the field's affine part (least squares over the image)
    # removed. An affine disparity bias maps every plane to a plane, turned and shifted, so a view of the floor or
    # of one wall cannot tell it from a pose change; this separates what that part costs from the bending.
    "bending": NoiseModel(bias_affine=False),
    "strong": NoiseModel(disparity_sigma_px=0.3, bias_amplitude_px=0.08, flying_probability=0.5, edge_jump=0.03, blob_fraction=0.05,
                         grazing_cos_drop=0.14, grazing_cos_soft=0.28, min_range_m=0.3, max_range_m=12.0),
}


def _lerp_weights(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) linear-interpolation matrix from ``n_in`` grid nodes spanning ``n_out`` pixels."""
    x = np.linspace(0.0, n_in - 1.0, n_out)
    i = np.minimum(np.floor(x).astype(int), n_in - 2)
    f = (x - i).astype(np.float32)
    w = np.zeros((n_out, n_in), dtype=np.float32)
    w[np.arange(n_out), i], w[np.arange(n_out), i + 1] = 1.0 - f, f
    return w


def upsample(coarse: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear upsampling of an ``(h, w)`` grid spanning the image to ``(height, width)``."""
    return _lerp_weights(height, coarse.shape[0]) @ coarse.astype(np.float32) @ _lerp_weights(width, coarse.shape[1]).T


def blob_dropouts(frames: int, height: int, width: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(N, H, W) mask of ~``fraction`` of the pixels lost in blobs (~1/20 of the image width).

    40 % of it are holes in every frame (what pooling cannot fill), the rest
    flickers: blobs of a field that is 60 % static and 40 % new each frame.
    """
    gw = 22
    gh = max(2, round(20 * height / width) + 2)
    static = rng.standard_normal((gh, gw))
    field = np.sqrt(0.6) * static + np.sqrt(0.4) * rng.standard_normal((frames, gh, gw))
    wv, wu = _lerp_weights(height, gh), _lerp_weights(width, gw)
    # Interpolating unit-variance nodes shrinks the variance by mean(Σw²) per axis: undo it in the thresholds.
    std = np.sqrt(np.mean(np.sum(wv**2, axis=1)) * np.mean(np.sum(wu**2, axis=1)))
    hole = (wv @ static.astype(np.float32) @ wu.T) > np.float32(std * NormalDist().inv_cdf(1.0 - 0.4 * fraction))
    threshold = np.float32(std * NormalDist().inv_cdf(1.0 - 0.6 * fraction))
    drop = np.empty((frames, height, width), dtype=bool)
    buf = np.empty((height, width), dtype=np.float32)
    for k in range(frames):
        np.matmul(wv @ field[k].astype(np.float32), wu.T, out=buf)
        np.greater(buf, threshold, out=drop[k])
        drop[k] |= hole
    return drop


def bias_field(height: int, width: int, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth disparity bias (px): an offset plus a few plane waves of 0.2–1.2 cycles per image, max |.| = amplitude."""
    u = np.arange(width) / width  # isotropic, in image widths
    v = np.arange(height) / width
    field = np.full((height, width), rng.uniform(-0.6, 0.6))
    for _ in range(5):
        f, a, phase = rng.uniform(0.2, 1.2), rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.0, 2.0 * np.pi)
        au, av = 2.0 * np.pi * f * np.cos(a) * u, 2.0 * np.pi * f * np.sin(a) * v + phase
        # cos(au + av) as a sum of two outer products (separable, no full-size trigonometry)
        field += rng.uniform(0.3, 1.0) * (np.outer(np.cos(av), np.cos(au)) - np.outer(np.sin(av), np.sin(au)))
    return (field * (amplitude / np.abs(field).max())).astype(np.float32)


def affine_part(field: np.ndarray) -> np.ndarray:
    """The least-squares fit ``a + b·u + c·v`` of an image over all its pixels. In disparity, such a bias maps
    every plane to a plane: ``1/z`` of a plane is affine in the pixel coordinates, and stays so."""
    h, w = field.shape
    v, u = np.mgrid[0:h, 0:w]
    design = np.stack([np.ones(h * w), u.ravel() / w, v.ravel() / w], axis=1)
    coeffs, *_ = np.linalg.lstsq(design, field.ravel().astype(float), rcond=None)
    return (design @ coeffs).reshape(h, w).astype(field.dtype)


def _window(a: np.ndarray, radius: int, fn) -> np.ndarray:
    """Separable (2r+1)² min/max filter (``fn`` = np.fmin / np.fmax, NaN-ignoring, edges clamped)."""
    out = a
    for axis in (0, 1):
        padded = np.pad(out, [(radius, radius) if ax == axis else (0, 0) for ax in (0, 1)], mode="edge")
        n = out.shape[axis]
        acc = padded.take(np.arange(0, n), axis=axis)
        for k in range(1, 2 * radius + 1):
            acc = fn(acc, padded.take(np.arange(k, k + n), axis=axis))
        out = acc
    return out


def edge_band(hit: Hit, relative_jump: float) -> np.ndarray:
    """Pixels within ~2 px of a depth discontinuity between two different surfaces."""
    z = np.where(np.isfinite(hit.depth), hit.depth, np.float32(1e6))
    edge = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        jump = (hit.surface[tuple(a)] != hit.surface[tuple(b)]) & (
            np.abs(z[tuple(a)] - z[tuple(b)]) > relative_jump * np.minimum(z[tuple(a)], z[tuple(b)])
        )
        edge[tuple(a)] |= jump
        edge[tuple(b)] |= jump
    return _window(edge.astype(np.uint8), 1, np.fmax).astype(bool)


def confidence_base(hit: Hit, edge: np.ndarray, model: NoiseModel, rng: np.random.Generator) -> np.ndarray:
    """Static part of the ZED confidence: range, grazing incidence, edges and (smooth) texture."""
    h, w = hit.depth.shape
    z = np.nan_to_num(hit.depth, nan=model.max_range_m)
    texture = np.clip(upsample(rng.random((6, 10)), h, w), 0.0, 1.0)
    grazing = np.clip((0.5 - hit.cos_incidence) / 0.4, 0.0, 1.0)
    return (1.0 + 30.0 * (z / model.max_range_m) ** 2 + 45.0 * grazing + 40.0 * edge + 6.0 * texture).astype(np.float32)


def noisy_frames(
    hit: Hit,
    fx: float,
    baseline_m: float,
    model: NoiseModel,
    frames: int,
    rng: np.random.Generator,
    px_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``frames`` noisy depth maps (N, H, W, metres, NaN = no data), their confidence, and the bias field (px).

    ``px_scale`` converts the model's HD720 pixels into this image's (width / 1280).

    Works in place on two (N, H, W) buffers: on this kind of machine every
    fresh large array costs as much as the arithmetic on it.
    """
    h, w = hit.depth.shape
    fb = np.float32(fx * baseline_m)
    bias = bias_field(h, w, px_scale * model.bias_amplitude_px * rng.uniform(0.75, 1.25), rng)
    if not model.bias_affine:
        bias -= affine_part(bias)
    edge = edge_band(hit, model.edge_jump)
    conf0 = confidence_base(hit, edge, model, rng)
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity0 = np.where(np.isfinite(hit.depth), fb / hit.depth, np.float32(np.nan)) + bias

    # Flying pixels: somewhere between the nearest and farthest depth around the edge.
    ev, eu = np.nonzero(edge)
    near = _window(hit.depth, 2, np.fmin)[ev, eu]
    far = _window(hit.depth, 2, np.fmax)[ev, eu]
    fly = (rng.random((frames, len(ev))) < model.flying_probability) & np.isfinite(far)
    z_fly = near + rng.random((frames, len(ev)), dtype=np.float32) * (far - near)
    fly_shift = np.where(fly, fb / z_fly - fb / hit.depth[ev, eu], np.float32(0.0))

    d = rng.standard_normal((frames, h, w), dtype=np.float32)
    conf = np.abs(d)
    conf *= np.float32(3.0)
    conf += conf0
    conf[:, ev, eu] += np.float32(20.0) * fly
    d *= np.float32(px_scale * model.disparity_sigma_px)
    d += disparity0
    d[:, ev, eu] += fly_shift
    lost = ~(d > 0.05)
    np.divide(fb, d, out=d)  # disparity -> depth, in place

    # Drop-outs: blobs, grazing incidence (certain below grazing_cos_drop, then fading out), range.
    lost |= blob_dropouts(frames, h, w, model.blob_fraction, rng)
    soft = np.clip((model.grazing_cos_soft - hit.cos_incidence) / (model.grazing_cos_soft - model.grazing_cos_drop), 0, 1)
    gv, gu = np.nonzero(soft > 0)
    lost[:, gv, gu] |= rng.random((frames, len(gv))) < soft[gv, gu]
    lost |= ~((hit.depth >= model.min_range_m) & (hit.depth <= model.max_range_m))
    d[lost] = np.nan
    np.clip(conf, 1.0, 100.0, out=conf)
    conf[lost] = 100.0
    return d, conf, bias
