#!/usr/bin/env python3
"""Loads a Monodepth2 model folder written by `worker export` / `coordinator export --format monodepth2` into
the PyTorch transcription of Monodepth2's network (monodepth2_model.py) the way its test_simple.py does, runs
it on images, and compares its scaled disparity with the `<stem>_disp.npy` that `worker predict` wrote:

    python3 bench/monodepth2_parity.py --model DIR --pred PRED_DIR IMAGE [IMAGE ...] [--tolerance 1e-4]

encoder.pth is loaded with test_simple.py's filter (its entries that the encoder has; `height`, `width` and
`use_stereo` are read), depth.pth and uncertainty.pth strictly into DepthDecoders. Images are fed at the
encoder's `width` x `height` (give images of that size: test_simple.py resizes with PIL's LANCZOS, `worker
predict` with its own filter, and this compares networks, not resizers). Prints one line per image and the
largest relative difference; exits 1 above the tolerance. Needs torch, numpy and Pillow.
"""

import argparse
import os
import sys

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from monodepth2_model import DepthDecoder, ResnetEncoder, disp_to_depth  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="folder with encoder.pth, depth.pth, uncertainty.pth")
    ap.add_argument("--pred", required=True, help="worker predict's output folder")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="largest relative difference allowed")
    ap.add_argument("images", nargs="+")
    args = ap.parse_args()
    torch.set_grad_enabled(False)

    encoder = ResnetEncoder()
    loaded = torch.load(os.path.join(args.model, "encoder.pth"), map_location="cpu")
    feed_h, feed_w = int(loaded["height"]), int(loaded["width"])
    filtered = {k: v for k, v in loaded.items() if k in encoder.state_dict()}
    missing = set(encoder.state_dict()) - set(filtered)
    if missing:
        sys.exit(f"encoder.pth lacks {sorted(missing)[:8]}")
    encoder.load_state_dict(filtered)
    encoder.eval()
    decoder = DepthDecoder()
    decoder.load_state_dict(torch.load(os.path.join(args.model, "depth.pth"), map_location="cpu"))
    decoder.eval()
    sigma = DepthDecoder()
    sigma.load_state_dict(torch.load(os.path.join(args.model, "uncertainty.pth"), map_location="cpu"))
    print(
        f"loaded {args.model}: {feed_w}x{feed_h}, use_stereo={bool(loaded['use_stereo'])}, "
        f"{len(filtered)} encoder and {len(decoder.state_dict())} decoder tensors"
    )

    worst = 0.0
    for path in args.images:
        img = Image.open(path).convert("RGB")
        if img.size != (feed_w, feed_h):
            sys.exit(f"{path}: {img.size[0]}x{img.size[1]}, expected the network's {feed_w}x{feed_h}")
        x = torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1)[None]
        disp = decoder(encoder(x))[("disp", 0)]
        scaled, _ = disp_to_depth(disp, 0.1, 100.0)
        ours_path = os.path.join(args.pred, os.path.splitext(os.path.basename(path))[0] + "_disp.npy")
        ours = np.load(ours_path)
        theirs = scaled.numpy()
        if ours.shape != theirs.shape or ours.dtype != np.float32:
            sys.exit(f"{ours_path}: {ours.dtype} {ours.shape}, PyTorch gives float32 {theirs.shape}")
        rel = float(np.max(np.abs(ours - theirs) / np.abs(theirs)))
        worst = max(worst, rel)
        print(
            f"{os.path.basename(path)}: disparity {theirs.min():.5f}..{theirs.max():.5f}, "
            f"max relative difference {rel:.3e}"
        )
    print(f"max relative difference over {len(args.images)} images: {worst:.3e} (tolerance {args.tolerance:g})")
    return 0 if worst <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
