"""Export the trained U-Net to ONNX (FP32), quantise it to INT8, and write the manifest.

    python -m uscal.models.needle.export --checkpoint build/needle/unet.pt

FP32: one self-contained ONNX file (TorchScript exporter, opset 17, weights inside).
INT8: static QDQ quantisation with onnxruntime (per-channel int8 weights, uint8
activations: the U8S8 kernels are onnxruntime's fast path on x86 AVX2; S8S8 measured 1.2x
slower here), calibrated on held-out synthetic images, after `quant_pre_process` (dynamic
quantisation is slower than FP32 for conv nets: not used). The manifest
records each file's SHA-256, which the runtime checks before loading.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from uscal.models.needle import synth
from uscal.models.needle.preprocess import INPUT_SIZE, to_input

WEIGHTS = Path(__file__).parent / "weights"
CALIBRATION_SEED = 7000  # neither training (1000, 1001) nor the benchmark (9000+)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_fp32(checkpoint: Path, out: Path) -> None:
    import torch

    from uscal.models.needle.unet import UNet

    model = UNet()
    model.load_state_dict(torch.load(checkpoint, map_location="cpu", weights_only=True))
    model.eval()
    dummy = torch.zeros(1, 1, INPUT_SIZE, INPUT_SIZE)
    torch.onnx.export(
        model,
        (dummy,),
        str(out),
        input_names=["image"],
        output_names=["logits"],
        opset_version=17,
        dynamo=False,
    )


class _Reader:
    """onnxruntime CalibrationDataReader over held-out synthetic images."""

    def __init__(self, count: int) -> None:
        self._items = iter(
            [{"image": to_input(s.image)} for s in synth.batch(CALIBRATION_SEED, count)]
        )

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._items, None)


def quantise(fp32: Path, out: Path, calibration_images: int) -> None:
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32), str(prepared))
        quantize_static(
            str(prepared),
            str(out),
            _Reader(calibration_images),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            weight_type=QuantType.QInt8,
            activation_type=QuantType.QUInt8,
            calibrate_method=CalibrationMethod.MinMax,
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, default=Path("build/needle/unet.pt"))
    p.add_argument("--train-info", type=Path, default=None, help="train.json (default: beside)")
    p.add_argument("--out", type=Path, default=WEIGHTS)
    p.add_argument("--calibration-images", type=int, default=200)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    fp32, int8 = args.out / "needle_fp32.onnx", args.out / "needle_int8.onnx"
    export_fp32(args.checkpoint, fp32)
    quantise(fp32, int8, args.calibration_images)
    info_path = args.train_info or args.checkpoint.parent / "train.json"
    manifest = {
        "schema": "uscal.needle-model/1",
        "input": {"name": "image", "shape": [1, 1, INPUT_SIZE, INPUT_SIZE], "scale": "x/255"},
        "output": {"name": "logits", "threshold_probability": 0.5},
        "files": {
            "fp32": {"file": fp32.name, "sha256": sha256(fp32), "bytes": fp32.stat().st_size},
            "int8": {"file": int8.name, "sha256": sha256(int8), "bytes": int8.stat().st_size},
        },
        "training": json.loads(info_path.read_text()) if info_path.exists() else None,
        "calibration": {"seed": CALIBRATION_SEED, "images": args.calibration_images},
    }
    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(json.dumps(manifest["files"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
