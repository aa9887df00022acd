"""The one place that turns a US image into the network's input, and a mask into its target."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

INPUT_SIZE = 128


def grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """8-bit grey from grey or BGR input."""
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    return image


def to_input(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    """1 x 1 x 128 x 128 float32 in [0, 1]: the image resized (area) to the network's size."""
    small = cv2.resize(grey(image), (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_AREA)
    return np.asarray(small, np.float32)[None, None] / 255.0


def to_target(mask: NDArray[np.uint8]) -> NDArray[np.float32]:
    """The needle mask at the network's size: a pixel is needle when a quarter of it is."""
    small = cv2.resize(
        mask.astype(np.float32), (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_AREA
    )
    return np.asarray(small > 0.25, np.float32)
