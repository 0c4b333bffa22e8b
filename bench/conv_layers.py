"""PyTorch twin of `common/examples/conv_layers.rs`: every convolution shape of DepthNet (ResNet18 encoder,
Monodepth2 decoder) at 640x192, timed alone, forward (no grad) and forward + backward, median of 5 after a
warm-up, 2 threads. The `count` column is how often the shape occurs in one DepthNet with both decoders.

    B=1 python3 bench/conv_layers.py
"""

import os
import time

import torch
import torch.nn.functional as F

# name, ci, co, h, w, kernel, stride, pad, reflect, elu, count
LAYERS = [
    ("enc.conv1", 3, 64, 192, 640, 7, 2, 3, False, False, 1),
    ("enc.l1", 64, 64, 48, 160, 3, 1, 1, False, False, 4),
    ("enc.l2s2", 64, 128, 48, 160, 3, 2, 1, False, False, 1),
    ("enc.l2", 128, 128, 24, 80, 3, 1, 1, False, False, 3),
    ("enc.l3s2", 128, 256, 24, 80, 3, 2, 1, False, False, 1),
    ("enc.l3", 256, 256, 12, 40, 3, 1, 1, False, False, 3),
    ("enc.l4s2", 256, 512, 12, 40, 3, 2, 1, False, False, 1),
    ("enc.l4", 512, 512, 6, 20, 3, 1, 1, False, False, 3),
    ("dec4.0", 512, 256, 6, 20, 3, 1, 1, True, True, 2),
    ("dec4.1", 512, 256, 12, 40, 3, 1, 1, True, True, 2),
    ("dec3.0", 256, 128, 12, 40, 3, 1, 1, True, True, 2),
    ("dec3.1", 256, 128, 24, 80, 3, 1, 1, True, True, 2),
    ("dec2.0", 128, 64, 24, 80, 3, 1, 1, True, True, 2),
    ("dec2.1", 128, 64, 48, 160, 3, 1, 1, True, True, 2),
    ("dec1.0", 64, 32, 48, 160, 3, 1, 1, True, True, 2),
    ("dec1.1", 96, 32, 96, 320, 3, 1, 1, True, True, 2),
    ("dec0.0", 32, 16, 96, 320, 3, 1, 1, True, True, 2),
    ("dec0.1", 16, 16, 192, 640, 3, 1, 1, True, True, 2),
    ("disp0", 16, 1, 192, 640, 3, 1, 1, True, False, 2),
    ("disp1", 32, 1, 96, 320, 3, 1, 1, True, False, 2),
    ("disp2", 64, 1, 48, 160, 3, 1, 1, True, False, 2),
    ("disp3", 128, 1, 24, 80, 3, 1, 1, True, False, 2),
]


def main():
    torch.set_num_threads(int(os.environ.get("THREADS", "2")))
    b = int(os.environ.get("B", "1"))
    only = os.environ.get("LAYER")
    total_f = total_fb = 0.0
    print("layer\tfwd_ms\tfwd+bwd_ms\tcount")
    for name, ci, co, h, w, k, s, p, refl, elu, n in LAYERS:
        if only and only != name:
            continue
        # The image needs no gradient, as in the networks.
        x = torch.randn(b, ci, h, w, requires_grad=name != "enc.conv1")
        wt = (torch.randn(co, ci, k, k) * 0.05).requires_grad_()
        bias = torch.zeros(co, requires_grad=True)

        def f():
            xx = F.pad(x, (p, p, p, p), mode="reflect") if refl else x
            y = F.conv2d(xx, wt, bias, stride=s, padding=0 if refl else p)
            return F.elu(y) if elu else y

        def run(bwd):
            ts = []
            for _ in range(6):
                t0 = time.perf_counter()
                if bwd:
                    f().sum().backward()
                else:
                    with torch.no_grad():
                        f()
                ts.append((time.perf_counter() - t0) * 1e3)
            ts = sorted(ts[1:])
            return ts[len(ts) // 2]

        fwd, fb = run(False), run(True)
        total_f += fwd * n
        total_fb += fb * n
        print(f"{name}\t{fwd:.2f}\t{fb:.2f}\t{n}")
    print(f"total\t{total_f:.1f}\t{total_fb:.1f}")


if __name__ == "__main__":
    main()
