"""Needle tip detection with the shipped U-Net (onnxruntime; the daemon's runtime path).

The image (any size, grey or colour) is resized to the network's input; the needle
probability map is resized back to the image's own pixels and thresholded; then the shared
geometry (`tip.tip_from_mask`): the largest component, a line fit, the tip as the end that
entered the image first, sub-pixel refinement along the axis on the image's intensity.
Confidence = mean needle probability on the component x the line fit's straightness and
length; low confidence, no needle and two needles are refusals with the reason.

Each model file is checked against the SHA-256 in `weights/manifest.json` before loading,
and its input and output against the manifest: a missing, corrupt or mismatched file is a
ModelError that says what to do, and start-up stops on it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from uscal.models.needle import classical
from uscal.models.needle.preprocess import INPUT_SIZE, grey, to_input
from uscal.models.needle.tip import TipResult, tip_from_mask

WEIGHTS = Path(__file__).parent / "weights"
MIN_CONFIDENCE = 0.3
VARIANTS = ("int8", "fp32")


class ModelError(RuntimeError):
    """The model cannot be used (missing, corrupt, mismatched), with the remedy."""


def _manifest(weights: Path) -> dict[str, Any]:
    path = weights / "manifest.json"
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ModelError(f"needle model manifest {path} is missing: reinstall uscal") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError(f"needle model manifest {path} is unreadable ({exc}): reinstall") from exc
    if data.get("schema") != "uscal.needle-model/1":
        raise ModelError(f"{path}: unknown schema {data.get('schema')!r}: reinstall uscal")
    return data


class NeedleModel:
    """One ONNX variant (`int8` or `fp32`) in an onnxruntime session."""

    def __init__(self, variant: str = "int8", threads: int = 1, weights: Path = WEIGHTS) -> None:
        if variant not in VARIANTS:
            raise ModelError(f"needle model {variant!r}: choose one of {', '.join(VARIANTS)}")
        manifest = _manifest(weights)
        entry = manifest["files"][variant]
        path = weights / entry["file"]
        try:
            blob = path.read_bytes()
        except OSError as exc:
            raise ModelError(
                f"needle model {path} cannot be read ({exc}): reinstall uscal"
            ) from exc
        digest = hashlib.sha256(blob).hexdigest()
        if digest != entry["sha256"]:
            raise ModelError(
                f"needle model {path} is corrupt or was changed: SHA-256 {digest[:16]}..., the "
                f"manifest says {entry['sha256'][:16]}...; reinstall uscal, or re-export it "
                "with `python -m uscal.models.needle.export`"
            )
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(blob, options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"needle model {path} does not load in onnxruntime: {exc}") from exc
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        want = manifest["input"]
        if (
            len(inputs) != 1
            or inputs[0].name != want["name"]
            or list(inputs[0].shape) != want["shape"]
            or [o.name for o in outputs] != [manifest["output"]["name"]]
        ):
            raise ModelError(
                f"needle model {path} does not match its manifest: input "
                f"{[(i.name, i.shape) for i in inputs]}, expected {want['name']} {want['shape']}"
            )
        self.variant = variant
        self.threads = threads
        self.threshold = float(manifest["output"]["threshold_probability"])
        self.path = path

    def probabilities(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Needle probability per pixel of `image` (its own size)."""
        logits = self.session.run(None, {"image": to_input(image)})[0][0, 0]
        prob = 1.0 / (1.0 + np.exp(-logits))
        h, w = image.shape[:2]
        return np.asarray(cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)

    def find_tip(self, image: NDArray[np.uint8], insertion: str = "auto") -> TipResult:
        g = grey(image)
        if min(g.shape) < 16:
            return TipResult(False, reason=f"image of {g.shape[1]}x{g.shape[0]} px is too small")
        prob = self.probabilities(g)
        mask = (prob > self.threshold).astype(np.uint8)
        # Components smaller than a network pixel are noise, not echoes.
        scale = (g.shape[0] / INPUT_SIZE) * (g.shape[1] / INPUT_SIZE)
        mask = _drop_specks(mask, int(max(4, 2 * scale)))
        intensity = np.asarray(cv2.GaussianBlur(g.astype(np.float64), (0, 0), 0.5), np.float64)
        result = tip_from_mask(intensity, mask, insertion, min_length_px=15.0 * g.shape[1] / 256)
        if not result.found:
            return result
        needle_prob = float(prob[mask.astype(bool)].mean())
        confidence = needle_prob * result.confidence
        if confidence < MIN_CONFIDENCE:
            return TipResult(
                False,
                reason=f"needle echo unclear (confidence {confidence:.2f}): "
                "check the needle is in the image plane and the gain",
                confidence=confidence,
            )
        return replace(result, confidence=confidence)


class Detector(Protocol):
    def find_tip(self, image: NDArray[np.uint8], insertion: str = "auto") -> TipResult: ...


class _Classical:
    """The classical baseline behind the same interface."""

    def find_tip(self, image: NDArray[np.uint8], insertion: str = "auto") -> TipResult:
        return classical.find_tip(image, insertion)


def load_detector(kind: str, threads: int = 1) -> Detector:
    """The INT8 or FP32 model, or the classical baseline (`kind` = int8 | fp32 | classical)."""
    if kind == "classical":
        return _Classical()
    return NeedleModel(kind, threads)


def _drop_specks(mask: NDArray[np.uint8], min_area: int) -> NDArray[np.uint8]:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    return np.asarray(keep[labels], np.uint8)
