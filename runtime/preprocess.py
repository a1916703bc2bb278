"""Letterbox preprocessing for the backbone, with the transform recorded so boxes and K map both ways.

The image is resized keeping its aspect ratio by the spec's named rule ``image.resize`` (``linear``: cv2.INTER_LINEAR;
``area``, formats 1 and 2: cv2.INTER_AREA when shrinking, INTER_LINEAR when growing): to about
``image.input_pixels`` pixels with the long side at most ``image.input_long_side`` (the pixel budget of format-2
specs: a wide frame keeps more rows at the same cost), or, without ``input_pixels``, so that its long side becomes
``image.input_long_side``. It is then padded at the bottom and right with ``image.pad_value`` to multiples
of ``image.stride``. That padded uint8 image is the backbone input of a spec-format-5 bundle, which normalises it
inside its graph; older bundles take it normalised here to ``(rgb - mean) / std`` as a (1, 3, H, W) float32
tensor (spec ``image``). :func:`backbone_input` makes either.

Pixel centres sit at integer coordinates in both frames, so a point x of the original image lands at
``(x + 0.5) * sx - 0.5`` in the backbone input, with ``sx = resized width / original width`` (the mapping
cv2.resize itself uses); padding at the bottom/right does not move anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from catfree3d.models_spec import ImageSpec, Spec
from catfree3d.runtime.errors import InputError


@dataclass(frozen=True)
class LetterboxTransform:
    """The recorded letterbox: original (W, H) -> resized (w, h) -> padded input (W_in, H_in), all pixels."""

    original_size: tuple[int, int]
    resized_size: tuple[int, int]
    input_size: tuple[int, int]

    @classmethod
    def fit(cls, width: int, height: int, long_side: int, stride: int,
            pixels: int | None = None) -> LetterboxTransform:
        """The letterbox of a ``width`` x ``height`` image, padded to multiples of ``stride``: resized to about
        ``pixels`` pixels with the long side at most ``long_side``, or (``pixels`` None) long side -> ``long_side``."""
        if width < 1 or height < 1:
            raise InputError(f"image size must be at least 1 x 1 pixels, got {width} x {height}")
        ratio = long_side / max(width, height)
        if pixels is not None:
            ratio = min(ratio, math.sqrt(pixels / (width * height)))
        w, h = max(1, round(width * ratio)), max(1, round(height * ratio))
        pad_w, pad_h = math.ceil(w / stride) * stride, math.ceil(h / stride) * stride
        return cls((int(width), int(height)), (int(w), int(h)), (int(pad_w), int(pad_h)))

    @classmethod
    def for_spec(cls, width: int, height: int, image_spec: ImageSpec) -> LetterboxTransform:
        """The letterbox the spec's ``image`` section prescribes for a ``width`` x ``height`` image."""
        return cls.fit(width, height, image_spec.input_long_side, image_spec.stride, image_spec.input_pixels)

    @property
    def scale(self) -> np.ndarray:
        """(sx, sy): resized over original size, per axis (they differ by rounding only)."""
        return np.array(self.resized_size, dtype=np.float64) / np.array(self.original_size, dtype=np.float64)

    def points_to_input(self, points: np.ndarray) -> np.ndarray:
        """Original-image pixel points (..., 2) -> backbone-input pixels (..., 2)."""
        return (np.asarray(points, dtype=np.float64) + 0.5) * self.scale - 0.5

    def points_to_original(self, points: np.ndarray) -> np.ndarray:
        """Backbone-input pixel points (..., 2) -> original-image pixels (..., 2)."""
        return (np.asarray(points, dtype=np.float64) + 0.5) / self.scale - 0.5

    def boxes_to_input(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (..., 4) xyxy in original pixels -> xyxy in backbone-input pixels."""
        b = np.asarray(boxes, dtype=np.float64)
        return self.points_to_input(b.reshape(b.shape[:-1] + (2, 2))).reshape(b.shape)

    def boxes_to_original(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (..., 4) xyxy in backbone-input pixels -> xyxy in original pixels."""
        b = np.asarray(boxes, dtype=np.float64)
        return self.points_to_original(b.reshape(b.shape[:-1] + (2, 2))).reshape(b.shape)

    def K_to_input(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics (3, 3) of the original image -> intrinsics of the backbone input."""
        return self._affine() @ np.asarray(K, dtype=np.float64)

    def K_to_original(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics (3, 3) of the backbone input -> intrinsics of the original image."""
        return np.linalg.solve(self._affine(), np.asarray(K, dtype=np.float64))

    def _affine(self) -> np.ndarray:
        """The 3x3 pixel map original -> input: x' = sx x + (sx - 1) / 2, same in y."""
        sx, sy = self.scale
        return np.array([[sx, 0.0, (sx - 1.0) / 2.0], [0.0, sy, (sy - 1.0) / 2.0], [0.0, 0.0, 1.0]])


def check_image(image_rgb: np.ndarray) -> np.ndarray:
    """The image as a (H, W, 3) uint8 array, or InputError naming what is wrong."""
    if not isinstance(image_rgb, np.ndarray):
        raise InputError(f"image must be a numpy array (H, W, 3) uint8, got {type(image_rgb).__name__}")
    if image_rgb.dtype != np.uint8:
        raise InputError(f"image must be uint8 RGB, got dtype {image_rgb.dtype}")
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.shape[0] < 1 or image_rgb.shape[1] < 1:
        raise InputError(f"image must have shape (H, W, 3), got {image_rgb.shape}")
    return image_rgb


def letterbox(image_rgb: np.ndarray, image_spec: ImageSpec) -> tuple[np.ndarray, LetterboxTransform]:
    """Resize and pad an RGB uint8 image (H, W, 3) as the spec says -> (H_in, W_in, 3) uint8 and its transform."""
    image_rgb = check_image(image_rgb)
    height, width = image_rgb.shape[:2]
    tf = LetterboxTransform.for_spec(width, height, image_spec)
    if tf.resized_size == tf.original_size:
        resized = image_rgb
    else:
        area = image_spec.resize == "area" and tf.resized_size[0] < width
        resized = cv2.resize(image_rgb, tf.resized_size, interpolation=cv2.INTER_AREA if area else cv2.INTER_LINEAR)
    pad_w, pad_h = tf.input_size[0] - tf.resized_size[0], tf.input_size[1] - tf.resized_size[1]
    padded = cv2.copyMakeBorder(resized, 0, pad_h, 0, pad_w, cv2.BORDER_CONSTANT, value=(image_spec.pad_value,) * 3)
    return padded, tf


def normalize(image_u8: np.ndarray, image_spec: ImageSpec) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (1, 3, H, W) float32 ``(x - mean) / std``: the backbone input of a bundle of spec
    format 4 or older."""
    h, w = image_u8.shape[:2]
    x = np.empty((1, 3, h, w), dtype=np.float32)
    for c in range(3):  # plane by plane: ~5x faster than a strided transpose of the whole image
        x[0, c] = image_u8[:, :, c]
    x -= np.float32(image_spec.normalize_mean)
    x /= np.float32(image_spec.normalize_std)
    return x


def backbone_input(padded: np.ndarray, spec: Spec, image_spec: ImageSpec | None = None) -> np.ndarray:
    """The backbone graph's input from a letterboxed (H, W, 3) uint8 RGB image: the image itself as
    (1, H, W, 3) uint8 when the graph normalises (:attr:`~catfree3d.models_spec.Spec.uint8_backbone`), else
    :func:`normalize` by ``image_spec`` (default the spec's)."""
    if spec.uint8_backbone:
        return np.ascontiguousarray(padded)[None]
    return normalize(padded, image_spec or spec.image)


def preprocess(image_rgb: np.ndarray, spec: Spec,
               image_spec: ImageSpec | None = None) -> tuple[np.ndarray, LetterboxTransform]:
    """Letterbox (``image_spec``, default the spec's) an (H, W, 3) uint8 RGB image into the backbone input
    (:func:`backbone_input`) -> that input and the recorded transform."""
    padded, tf = letterbox(image_rgb, image_spec or spec.image)
    return backbone_input(padded, spec, image_spec), tf
