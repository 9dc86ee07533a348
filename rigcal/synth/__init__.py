"""Synthetic rooms seen by ZED-like depth cameras, with ground truth: the test bed of every stage.

>>> from rigcal.synth import generate, write_scene
>>> scene = generate(scene="furnished", seed=3, width=320, height=180, frames=4)
>>> scene.truth.reference, sorted(scene.observations)[:2]
('cam0', ['cam0', 'cam1'])
"""

from __future__ import annotations

from .catalog import SCENES, SceneSpec
from .files import truth_json, write_scene
from .generate import SynthConfig, SyntheticScene, generate
from .noise import NOISE_MODELS, NoiseModel

__all__ = [
    "SCENES",
    "SceneSpec",
    "SynthConfig",
    "SyntheticScene",
    "generate",
    "truth_json",
    "write_scene",
    "NOISE_MODELS",
    "NoiseModel",
]
