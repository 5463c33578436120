"""PyTorch CPU twin of benches/nets_lib/src/*.rs: the same ResNet18 stage and SurfEmb U-Net (w = 1, BatchNorm in
train mode, bilinear x2 with align_corners=False), forward and forward+backward, fastest of REPS after one warm-up.
Prints one JSON line per case, like the Rust binary. Run it in a throw-away venv: pip install torch numpy."""
import json, statistics, sys, time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Block(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = self.b2(self.c2(F.relu(self.b1(self.c1(x)))))
        return F.relu(y + (self.down(x) if self.down is not None else x))


class UNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        ch = [64, 128, 256, 512]
        self.layers = nn.ModuleList(
            nn.Sequential(Block(64 if l == 0 else ch[l - 1], ch[l], 1 if l == 0 else 2), Block(ch[l], ch[l], 1))
            for l in range(4))
        self.skip = nn.ModuleList(nn.Conv2d(c, c, 1) for c in [64, 64, 128, 256, 512])
        self.up = nn.ModuleList(nn.Conv2d(i, o, 3, 1, 1) for i, o in [(768, 512), (640, 256), (320, 256), (320, 128)])
        self.orig = nn.Conv2d(128, 64, 3, 1, 1)
        self.last = nn.Conv2d(64, 13, 1)

    def forward(self, x):
        l0 = F.relu(self.bn1(self.conv1(x)))
        cur = F.max_pool2d(l0, 3, 2, 1)
        skips = [l0]
        for layer in self.layers:
            cur = layer(cur)
            skips.append(cur)
        up = lambda t: F.interpolate(t, scale_factor=2, mode="bilinear", align_corners=False)
        y = F.relu(self.skip[4](skips[4]))
        for i, l in enumerate([3, 2, 1, 0]):
            y = up(y)
            y = F.relu(self.up[i](torch.cat([y, F.relu(self.skip[l](skips[l]))], 1)))
        y = F.relu(self.orig(up(y)))
        return self.last(y)


def timed(reps, f):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    torch.manual_seed(0)
    a, c = torch.randn(1024, 1024), torch.randn(1024, 1024)
    t = timed(reps, lambda: a @ c)
    print(json.dumps({"lib": f"pytorch-{torch.__version__}", "case": "sgemm_1024", "res": 1024, "batch": 1,
                      "fwd_s": round(t, 5), "gflops": round(2 * 1024 ** 3 / t / 1e9, 1)}), flush=True)
    cases = [("resnet18_layer1_56px", 56), ("unet_64px", 64), ("unet_96px", 96)]
    for name, res in cases:
        if name.startswith("resnet"):
            net = nn.Sequential(Block(64, 64, 1), Block(64, 64, 1)).train()
            x = torch.randn(8, 64, res, res)
        else:
            net = UNet().train()
            x = torch.randn(8, 3, res, res)

        def fb():
            net.zero_grad(set_to_none=True)
            net(x).square().mean().backward()

        fwd = timed(reps, lambda: net(x))
        with torch.no_grad():
            fwd_nograd = timed(reps, lambda: net(x))
        fwdbwd = timed(reps, fb)
        print(json.dumps({"lib": f"pytorch-{torch.__version__}", "case": name, "res": res, "batch": 8,
                          "fwd_s": round(fwd, 4), "fwd_nograd_s": round(fwd_nograd, 4),
                          "fwdbwd_s": round(fwdbwd, 4), "threads": torch.get_num_threads()}), flush=True)


if __name__ == "__main__":
    main()
