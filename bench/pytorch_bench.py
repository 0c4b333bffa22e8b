#!/usr/bin/env python3
"""The networks and training steps of `worker bench` in PyTorch, for measuring the ratio side by side.

Same sizes, same layers, same losses, same output format as `worker bench` (median of N timed runs after one
warm-up, in milliseconds):

* DepthNet: ResNet18 encoder (torchvision layout, channel multiplier) with Monodepth2's disparity decoder
  (sigmoid) and a second decoder of the same layout for log sigma, 4 scales; inference is eval mode, b images.
* sup step: train-mode forward, every scale upsampled to full resolution, depth = 1/(min_disp + range*disp),
  the Laplacian likelihood over LiDAR pixels + unprojected point filtering (mu_S = 3, M = 10), backward, Adam.
* unsup step (MS): the pose network (ResNet18 on two stacked frames + pose decoder) twice, 3 source views
  (previous, next, stereo) x 4 scales = 12 full-resolution warps (grid_sample, border, align_corners=True),
  3 identity errors for auto-masking, the photometric error (0.85 SSIM + 0.15 L1, reflection-padded 3x3 SSIM),
  per-pixel minimum, uncertainty weighting (pe/sigma + mu_U log sigma), edge-aware smoothness, backward, Adam.

The Rust step also runs its augmentation and batch assembly (a few ms); this one starts from tensors.

    pip install torch            # CPU wheels also from the PyTorch index; not needed by CI
    python3 bench/pytorch_bench.py --threads 2 [--only full|full-b1|small|default|sampler] [--iters N]
    python3 bench/pytorch_bench.py --device cuda --only full --batch 12    # beside worker bench --device cuda
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

CONFIGS = [
    # name, width, height, batch, encoder width, decoder width (as worker/src/commands/bench.rs)
    ("full", 640, 192, 4, 1.0, 1.0),
    ("full-b1", 640, 192, 1, 1.0, 1.0),
    ("small", 192, 64, 4, 0.5, 0.5),
    ("default", 128, 64, 2, 0.25, 0.5),
]
MIN_DEPTH, MAX_DEPTH = 0.1, 100.0
MU_S, FILTER_M, MU_U, ALPHA, LAMBDA_SMOOTH, PE_FLOOR = 3.0, 10.0, 0.03, 0.85, 1e-3, 1e-4


def ch(c, width):
    """mdd_common::model::scaled_channels (round half away from zero, at least 4)."""
    return max(4, int(math.floor(c * width + 0.5)))


class BasicBlock(nn.Module):
    def __init__(self, c_in, c_out, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        skip = x if self.downsample is None else self.downsample(x)
        return F.relu(y + skip)


class Encoder(nn.Module):
    def __init__(self, width, frames):
        super().__init__()
        self.num_ch = [ch(64, width), ch(64, width), ch(128, width), ch(256, width), ch(512, width)]
        self.conv1 = nn.Conv2d(3 * frames, self.num_ch[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(self.num_ch[0])
        layers, c_in = [], self.num_ch[0]
        for i, c_out in enumerate(self.num_ch[1:]):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out, 1)))
            c_in = c_out
        self.layers = nn.ModuleList(layers)

    def forward(self, x):
        x = (x - 0.45) / 0.225
        feats = [F.relu(self.bn1(self.conv1(x)))]
        y = F.max_pool2d(feats[0], 3, 2, 1)
        for layer in self.layers:
            y = layer(y)
            feats.append(y)
        return feats


class Conv3x3(nn.Module):
    def __init__(self, c_in, c_out):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(c_in, c_out, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class Decoder(nn.Module):
    def __init__(self, enc, width, scales, sigmoid):
        super().__init__()
        dec = [ch(c, width) for c in (16, 32, 64, 128, 256)]
        self.up0, self.up1, self.heads = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for i in range(4, -1, -1):
            c_in = enc[4] if i == 4 else dec[i + 1]
            self.up0.append(Conv3x3(c_in, dec[i]))
            skip = enc[i - 1] if i > 0 else 0
            self.up1.append(Conv3x3(dec[i] + skip, dec[i]))
            self.heads.append(Conv3x3(dec[i], 1) if i < scales else nn.Identity())
        self.scales, self.sigmoid = scales, sigmoid

    def forward(self, feats):
        x, outs = feats[4], [None] * self.scales
        for k, i in enumerate(range(4, -1, -1)):
            x = F.elu(self.up0[k](x))
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], 1)
            x = F.elu(self.up1[k](x))
            if i < self.scales:
                y = self.heads[k](x)
                outs[i] = torch.sigmoid(y) if self.sigmoid else y
        return outs


class DepthNet(nn.Module):
    def __init__(self, enc_w, dec_w, scales=4):
        super().__init__()
        self.encoder = Encoder(enc_w, 1)
        self.depth = Decoder(self.encoder.num_ch, dec_w, scales, True)
        self.sigma = Decoder(self.encoder.num_ch, dec_w, scales, False)

    def forward(self, x):
        feats = self.encoder(x)
        return self.depth(feats), self.sigma(feats)


class PoseNet(nn.Module):
    def __init__(self, enc_w, dec_w):
        super().__init__()
        self.encoder = Encoder(enc_w, 2)
        c = ch(256, dec_w)
        self.squeeze = nn.Conv2d(self.encoder.num_ch[4], c, 1)
        self.pose0 = nn.Conv2d(c, c, 3, 1, 1)
        self.pose1 = nn.Conv2d(c, c, 3, 1, 1)
        self.pose2 = nn.Conv2d(c, 12, 1)

    def forward(self, a, b):
        f = self.encoder(torch.cat([a, b], 1))[4]
        x = F.relu(self.squeeze(f))
        x = F.relu(self.pose0(x))
        x = F.relu(self.pose1(x))
        out = 0.01 * self.pose2(x).mean(3).mean(2)
        out = out.view(-1, 2, 6)[:, 0]
        return out[:, :3], out[:, 3:]


def rot_from_axisangle(vec):
    angle = torch.sqrt((vec * vec).sum(1, keepdim=True) + 1e-12)
    axis = vec / (angle + 1e-7)
    ca, sa = torch.cos(angle), torch.sin(angle)
    c = 1 - ca
    x, y, z = axis[:, 0:1], axis[:, 1:2], axis[:, 2:3]
    rows = [
        [x * x * c + ca, x * y * c - z * sa, z * x * c + y * sa],
        [x * y * c + z * sa, y * y * c + ca, y * z * c - x * sa],
        [z * x * c - y * sa, y * z * c + x * sa, z * z * c + ca],
    ]
    r = torch.zeros(vec.shape[0], 4, 4, device=vec.device, dtype=vec.dtype)
    r[:, 3, 3] = 1
    for i in range(3):
        for j in range(3):
            r[:, i, j] = rows[i][j][:, 0]
    return r


def transformation_from_parameters(aa, t, invert):
    r = rot_from_axisangle(aa)
    tm = torch.eye(4, device=aa.device, dtype=aa.dtype).repeat(aa.shape[0], 1, 1)
    if invert:
        r = r.transpose(1, 2)
        t = -t
    tm[:, :3, 3] = t
    return r @ tm if invert else tm @ r


def ssim_term(x, y):
    pad = nn.ReflectionPad2d(1)
    x, y = pad(x), pad(y)
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    n = (2 * mu_x * mu_y + 0.01 ** 2) * (2 * sigma_xy + 0.03 ** 2)
    d = (mu_x ** 2 + mu_y ** 2 + 0.01 ** 2) * (sigma_x + sigma_y + 0.03 ** 2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def photometric_error(pred, target):
    l1 = (target - pred).abs().mean(1, keepdim=True)
    return ALPHA * ssim_term(pred, target).mean(1, keepdim=True) + (1 - ALPHA) * l1


def smoothness(disp, img):
    d = disp / (disp.mean(2, True).mean(3, True) + 1e-7)
    gx = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    gy = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    ix = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (gx * torch.exp(-ix)).mean() + (gy * torch.exp(-iy)).mean()


def to_depth(disp):
    lo, hi = 1 / MAX_DEPTH, 1 / MIN_DEPTH
    return 1 / (lo + (hi - lo) * disp)


def full_res(x, h, w):
    return x if x.shape[-2:] == (h, w) else F.interpolate(x, (h, w), mode="bilinear", align_corners=False)


class Data:
    """Random frames, LiDAR-like sparse depth (about 19 % of the pixels) and KITTI-like intrinsics."""

    def __init__(self, b, h, w, dev):
        g = torch.Generator().manual_seed(0)
        rand = lambda *s: torch.rand(*s, generator=g).to(dev)
        self.b, self.h, self.w = b, h, w
        self.frames = {f: rand(b, 3, h, w) for f in ("cur", "prev", "next", "stereo")}
        mask = (rand(b, 1, h, w) < 0.19).float()
        self.sparse = mask * (5 + 45 * rand(b, 1, h, w))
        k = torch.tensor([[0.58 * w, 0, 0.5 * w, 0], [0, 1.92 * h, 0.5 * h, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        self.k = k.repeat(b, 1, 1).to(dev)
        self.inv_k = torch.linalg.inv(k).repeat(b, 1, 1).to(dev)
        stereo = torch.eye(4)
        stereo[0, 3] = -0.54
        self.stereo = stereo.repeat(b, 1, 1).to(dev)
        ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
        self.grid = torch.stack([xs.flatten(), ys.flatten(), torch.ones(h * w)], 0).to(dev)


def sup_loss(net, data):
    disp, log_sigma = net(data.frames["cur"])
    gt, total = data.sparse, data.sparse.numel()
    mask = (gt > 0).float()
    n_d = mask.sum()
    n_u = total - n_d
    loss = 0
    for d, s in zip(disp, log_sigma):
        depth, s = to_depth(full_res(d, data.h, data.w)), full_res(s, data.h, data.w)
        inv = torch.exp(-s)
        lik = (((depth - gt).abs() * inv + MU_S * s) * mask).sum() / n_d.clamp(min=1)
        filt = ((FILTER_M * inv + MU_S * s) * (1 - mask)).sum() / n_u
        loss = loss + lik + filt
    return loss / len(disp)


def unsup_loss(net, pose, data):
    b, h, w = data.b, data.h, data.w
    fr = data.frames
    target = fr["cur"]
    sources = []
    aa, t = pose(fr["prev"], fr["cur"])
    sources.append(("prev", transformation_from_parameters(aa, t, True)))
    aa, t = pose(fr["cur"], fr["next"])
    sources.append(("next", transformation_from_parameters(aa, t, False)))
    sources.append(("stereo", data.stereo))
    identity = [photometric_error(fr[f], target) + 1e-5 * torch.randn(b, 1, h, w, device=target.device)
                for f, _ in sources]
    disp, log_sigma = net(target)
    photo, smooth = 0, 0
    for s, (d, ls) in enumerate(zip(disp, log_sigma)):
        depth, ls_full = to_depth(full_res(d, h, w)), full_res(ls, h, w)
        rays = data.inv_k[:, :3, :3] @ data.grid
        points = torch.cat([rays * depth.view(b, 1, -1), torch.ones(b, 1, h * w, device=d.device)], 1)
        errors = list(identity)
        for f, tm in sources:
            cam = ((data.k @ tm)[:, :3, :]) @ points
            pix = cam[:, :2] / (cam[:, 2:3] + 1e-7)
            pix = pix.view(b, 2, h, w).permute(0, 2, 3, 1)
            grid = torch.stack([pix[..., 0] / (w - 1), pix[..., 1] / (h - 1)], -1) * 2 - 1
            warped = F.grid_sample(fr[f], grid, padding_mode="border", align_corners=True)
            errors.append(photometric_error(warped, target))
        to_opt = torch.cat(errors, 1).min(1, keepdim=True)[0].clamp(min=PE_FLOOR)
        photo = photo + (to_opt * torch.exp(-ls_full) + MU_U * ls_full).mean()
        img_s = target if s == 0 else F.interpolate(target, d.shape[-2:], mode="bilinear", align_corners=False)
        smooth = smooth + smoothness(d, img_s) / 2 ** s
    n = len(disp)
    return photo / n + LAMBDA_SMOOTH * smooth / n


def timed(iters, dev, f):
    f()
    out = []
    for _ in range(max(1, iters)):
        if dev.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        f()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        out.append((time.perf_counter() - t) * 1e3)
    return sorted(out)[len(out) // 2]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--iters", type=int, default=3)
    p.add_argument("--only", default="all")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--batch", type=int, default=None, help="batch size instead of the configurations' own")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    dev = torch.device(a.device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        p.error(f"--device {a.device}: this PyTorch ({torch.__version__}) sees no CUDA device")
    where = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"{torch.get_num_threads()} threads"
    print(f"# mdd bench (pytorch {torch.__version__}, {where})")
    print(f"{'measurement':<34} {'median ms':>10}")
    for name, w, h, b, ew, dw in CONFIGS:
        if a.only not in ("all", name):
            continue
        b = a.batch or b
        label = f"{w}x{h} b{b} e{ew:g} d{dw:g}"
        data = Data(b, h, w, dev)
        net = DepthNet(ew, dw).to(dev)
        net.eval()
        with torch.no_grad():
            ms = timed(a.iters, dev, lambda: net(data.frames["cur"]))
        print(f"{label + ' inference':<34} {ms:>10.1f}", flush=True)
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)

        def sup_step():
            opt.zero_grad(set_to_none=True)
            sup_loss(net, data).backward()
            opt.step()

        print(f"{label + ' sup step':<34} {timed(a.iters, dev, sup_step):>10.1f}", flush=True)
        net_u, pose = DepthNet(ew, dw).to(dev).train(), PoseNet(ew, dw).to(dev).train()
        opt_u = torch.optim.Adam(list(net_u.parameters()) + list(pose.parameters()), lr=1e-4)

        def unsup_step():
            opt_u.zero_grad(set_to_none=True)
            unsup_loss(net_u, pose, data).backward()
            opt_u.step()

        print(f"{label + ' unsup step':<34} {timed(a.iters, dev, unsup_step):>10.1f}", flush=True)
    if a.only in ("all", "sampler"):
        b, c, h, w = 12, 3, 192, 640
        img = torch.rand(b, c, h, w, device=dev)
        u = torch.rand(b, h, w, device=dev) * (w + 3) - 2
        v = torch.rand(b, h, w, device=dev) * (h + 3) - 2
        grid = torch.stack([u / (w - 1), v / (h - 1)], -1) * 2 - 1
        sample = lambda i, g: F.grid_sample(i, g, padding_mode="border", align_corners=True)
        with torch.no_grad():
            fwd = timed(a.iters, dev, lambda: sample(img, grid))
        iv, gv = img.clone().requires_grad_(), grid.clone().requires_grad_()
        bwd = timed(a.iters, dev, lambda: sample(iv, gv).sum().backward())
        print(f"{'sampler 12x3x192x640 fwd':<34} {fwd:>10.1f}")
        print(f"{'sampler 12x3x192x640 fwd+bwd':<34} {bwd:>10.1f}")


if __name__ == "__main__":
    main()
