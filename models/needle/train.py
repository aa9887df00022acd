"""Train the needle U-Net on synthetic images (CPU, minutes), reproducibly from a seed.

    python -m uscal.models.needle.train --out build/needle      # then: ...needle.export

Training images come from `synth.batch(seed)`, validation from `seed + 1` (the held-out
benchmark uses other seeds again). Most steps train on 64 x 64 patches of the 128 x 128
input (70 % centred near the tip: the needle is a few per cent of the pixels), the last
ones on whole images. Loss: BCE (needle pixels weighted 5x) plus soft Dice. Writes the
weights (`unet.pt`), the loss log (`loss.jsonl`) and the settings (`train.json`).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from uscal.models.needle import synth
from uscal.models.needle.preprocess import INPUT_SIZE, to_input, to_target
from uscal.models.needle.unet import UNet

PATCH = 64


def dataset(seed: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs (N,1,128,128), targets (N,1,128,128) and tips in input pixels (N,2; nan: none)."""
    xs, ys, tips = [], [], []
    for sample in synth.batch(seed, count):
        xs.append(to_input(sample.image)[0])
        ys.append(to_target(sample.mask)[None])
        h, w = sample.image.shape
        if sample.tip is None:
            tips.append((np.nan, np.nan))
        else:
            tips.append((sample.tip[0] * INPUT_SIZE / w, sample.tip[1] * INPUT_SIZE / h))
    return np.stack(xs), np.stack(ys), np.array(tips)


def patches(
    rng: np.random.Generator, x: np.ndarray, y: np.ndarray, tips: np.ndarray, n: int
) -> tuple[torch.Tensor, torch.Tensor]:
    idx = rng.integers(0, len(x), n)
    out_x = np.empty((n, 1, PATCH, PATCH), np.float32)
    out_y = np.empty_like(out_x)
    for k, i in enumerate(idx):
        if not np.isnan(tips[i, 0]) and rng.random() < 0.7:
            cx, cy = tips[i] + rng.normal(0, 14, 2)
            x0 = int(np.clip(cx - PATCH / 2, 0, INPUT_SIZE - PATCH))
            y0 = int(np.clip(cy - PATCH / 2, 0, INPUT_SIZE - PATCH))
        else:
            x0, y0 = rng.integers(0, INPUT_SIZE - PATCH + 1, 2)
        out_x[k] = x[i, :, y0 : y0 + PATCH, x0 : x0 + PATCH]
        out_y[k] = y[i, :, y0 : y0 + PATCH, x0 : x0 + PATCH]
    return torch.from_numpy(out_x), torch.from_numpy(out_y)


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    bce = nn.functional.binary_cross_entropy_with_logits(
        logits, target, pos_weight=torch.tensor(5.0)
    )
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).sum() + 1) / (p.sum() + target.sum() + 1)
    return bce + dice


def _progress(step: int, total: int, loss: float, started: float) -> None:
    done = step / total
    bar = "#" * int(30 * done)
    eta = (time.monotonic() - started) / max(done, 1e-9) * (1 - done)
    sys.stderr.write(f"\r[{bar:<30}] {step}/{total} loss {loss:.4f} eta {eta:4.0f} s")
    sys.stderr.flush()


def train(
    out: Path, seed: int, images: int, steps: int, full_steps: int, threads: int
) -> dict[str, object]:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    x, y, tips = dataset(seed, images)
    vx, vy, _ = dataset(seed + 1, max(images // 10, 50))
    print(f"data: {len(x)} training, {len(vx)} validation images in {time.monotonic() - t0:.0f} s")
    model = UNet()
    optimiser = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=1e-4)
    total = steps + full_steps
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=3e-3, total_steps=total)
    rng = np.random.default_rng(seed)
    log = (out / "loss.jsonl").open("w")
    started = time.monotonic()
    for step in range(1, total + 1):
        model.train()
        if step <= steps:
            bx, by = patches(rng, x, y, tips, 16)
        else:
            idx = rng.integers(0, len(x), 8)
            bx, by = torch.from_numpy(x[idx]), torch.from_numpy(y[idx])
        loss = loss_fn(model(bx), by)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        if step % 25 == 0 or step == total:
            record: dict[str, float] = {"step": step, "loss": float(loss)}
            if step % 250 == 0 or step == total:
                record["val_loss"] = validate(model, vx, vy)
            log.write(json.dumps(record) + "\n")
            log.flush()
            _progress(step, total, float(loss), started)
    sys.stderr.write("\n")
    log.close()
    torch.save(model.state_dict(), out / "unet.pt")
    settings = {
        "seed": seed,
        "images": images,
        "patch_steps": steps,
        "full_steps": full_steps,
        "threads": threads,
        "parameters": sum(p.numel() for p in model.parameters()),
        "train_s": time.monotonic() - t0,
        "final_val_loss": validate(model, vx, vy),
        "torch": torch.__version__,
    }
    (out / "train.json").write_text(json.dumps(settings, indent=2))
    return settings


@torch.no_grad()
def validate(model: nn.Module, vx: np.ndarray, vy: np.ndarray) -> float:
    model.eval()
    losses = [
        float(loss_fn(model(torch.from_numpy(vx[i : i + 16])), torch.from_numpy(vy[i : i + 16])))
        for i in range(0, len(vx), 16)
    ]
    return float(np.mean(losses))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("build/needle"))
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--images", type=int, default=3000)
    p.add_argument("--steps", type=int, default=4000, help="patch steps")
    p.add_argument("--full-steps", type=int, default=600, help="whole-image steps at the end")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    settings = train(args.out, args.seed, args.images, args.steps, args.full_steps, args.threads)
    print(json.dumps(settings, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
