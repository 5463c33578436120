#!/usr/bin/env python3
"""Checks posemble's SurfEmb `.ckpt` files in real PyTorch (optional; needs torch and numpy, never part of the build
or the test suite).

    python scripts/check_ckpt_torch.py MEMBER.ckpt [MORE.ckpt ...] [--posemble target/debug/posemble] [--res 64]

For each file:
  1. torch.load(weights_only=False) and torch.load(weights_only=True) both give Lightning's dict (epoch,
     global_step, pytorch-lightning_version, state_dict, hyper_parameters) with the same tensors;
  2. the state dict loads with strict=True into a twin of SurfEmb's SurfaceEmbeddingModel built from the file's
     hyper_parameters (cnn = ResNetUNet on a torchvision resnet18, mlps = Sirens; the same module and attribute
     names as surfemb/dep/unet.py and siren.py, channel counts x width_multiplier, so w = 1 is SurfEmb's exact
     structure), in the same key order as the twin's own state_dict();
  3. dtypes (float32; num_batches_tracked int64 0-d), shared storage of the two encoder name sets;
  4. with --posemble, the twin's eval-mode forward of a seeded crop and its SIREN keys agree with
     `posemble forward` / `posemble keys` on the same file (relative L2), i.e. every tensor sits in the module
     SurfEmb would use it in.
torchvision is not needed: resnet18's modules are rebuilt here with torchvision's names.
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np
import torch
from torch import nn


class BasicBlock(nn.Module):
    """torchvision.models.resnet.BasicBlock (attribute names and order kept)."""

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x):
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision.models.resnet18 with its channel counts x w (base = 64 w)."""

    def __init__(self, base=64, num_classes=1000):
        super().__init__()
        self.inplanes = base
        self.conv1 = nn.Conv2d(3, base, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(base)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(base, 1)
        self.layer2 = self._make_layer(2 * base, 2)
        self.layer3 = self._make_layer(4 * base, 2)
        self.layer4 = self._make_layer(8 * base, 2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(8 * base, num_classes)

    def _make_layer(self, planes, stride):
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))
        layers = [BasicBlock(self.inplanes, planes, stride, downsample), BasicBlock(planes, planes)]
        self.inplanes = planes
        return nn.Sequential(*layers)


def convrelu(cin, cout, k, pad):
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=pad), nn.ReLU(inplace=True))


class ResNetUNet(nn.Module):
    """surfemb/dep/unet.py's ResNetUNet (registration order and names kept), channel counts x w."""

    def __init__(self, n_class, base=64, n_decoders=1):
        super().__init__()
        b = base
        self.base_model = ResNet18(b)
        self.base_layers = list(self.base_model.children())
        self.layer0 = nn.Sequential(*self.base_layers[:3])
        self.layer1 = nn.Sequential(*self.base_layers[3:5])
        self.layer2 = self.base_layers[5]
        self.layer3 = self.base_layers[6]
        self.layer4 = self.base_layers[7]
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.decoders = [dict(
            layer0_1x1=convrelu(b, b, 1, 0),
            layer1_1x1=convrelu(b, b, 1, 0),
            layer2_1x1=convrelu(2 * b, 2 * b, 1, 0),
            layer3_1x1=convrelu(4 * b, 4 * b, 1, 0),
            layer4_1x1=convrelu(8 * b, 8 * b, 1, 0),
            conv_up3=convrelu(4 * b + 8 * b, 8 * b, 3, 1),
            conv_up2=convrelu(2 * b + 8 * b, 4 * b, 3, 1),
            conv_up1=convrelu(b + 4 * b, 4 * b, 3, 1),
            conv_up0=convrelu(b + 4 * b, 2 * b, 3, 1),
            conv_original_size=convrelu(2 * b, b, 3, 1),
            conv_last=nn.Conv2d(b, n_class, 1),
        ) for _ in range(n_decoders)]
        for i, decoder in enumerate(self.decoders):
            for key, val in decoder.items():
                setattr(self, f"decoder{i}_{key}", val)

    def forward(self, x, dec_idx):
        layer0 = self.layer0(x)
        layer1 = self.layer1(layer0)
        layer2 = self.layer2(layer1)
        layer3 = self.layer3(layer2)
        layer4 = self.layer4(layer3)
        layers = [layer0, layer1, layer2, layer3, layer4]
        d = self.decoders[dec_idx]
        y = self.upsample(d["layer4_1x1"](layer4))
        for li in 3, 2, 1, 0:
            y = torch.cat([y, d[f"layer{li}_1x1"](layers[li])], dim=1)
            y = self.upsample(d[f"conv_up{li}"](y))
        return d["conv_last"](d["conv_original_size"](y))


class SineLayer(nn.Module):
    def __init__(self, cin, cout, omega_0=30.0):
        super().__init__()
        self.omega_0 = omega_0
        self.linear = nn.Linear(cin, cout)

    def forward(self, x):
        return torch.sin(self.omega_0 * self.linear(x))


class Siren(nn.Module):
    """surfemb/dep/siren.py's Siren(outermost_linear=True)."""

    def __init__(self, in_features, hidden_features, hidden_layers, out_features):
        super().__init__()
        net = [SineLayer(in_features, hidden_features)]
        net += [SineLayer(hidden_features, hidden_features) for _ in range(hidden_layers)]
        net.append(nn.Linear(hidden_features, out_features))
        self.net = nn.Sequential(*net)

    def forward(self, x):
        return self.net(x)


class SurfaceEmbeddingModel(nn.Module):
    """The modules of surfemb/surface_embedding.py's SurfaceEmbeddingModel (separate decoders)."""

    def __init__(self, n_objs, emb_dim=12, mlp_hidden_features=256, mlp_hidden_layers=2, width_multiplier=1.0,
                 separate_decoders=True, **_):
        super().__init__()
        assert separate_decoders, "the twin builds SurfEmb's default, one decoder per object"
        base = 64 * width_multiplier
        assert base == int(base), width_multiplier
        self.cnn = ResNetUNet(emb_dim + 1, int(base), n_objs)
        self.mlps = nn.Sequential(*[Siren(3, mlp_hidden_features, mlp_hidden_layers, emb_dim) for _ in range(n_objs)])


def rel_l2(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-30))


def check(path, posemble, res):
    print(f"== {path} ({os.path.getsize(path)} bytes)")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    assert type(ck) is dict, type(ck)
    want = ["epoch", "global_step", "pytorch-lightning_version", "state_dict", "hyper_parameters"]
    assert list(ck) == want, list(ck)
    safe = torch.load(path, map_location="cpu", weights_only=True)
    assert list(safe) == want and list(safe["state_dict"]) == list(ck["state_dict"])
    assert all(torch.equal(safe["state_dict"][k], v) for k, v in ck["state_dict"].items())
    print("torch.load: weights_only=False and weights_only=True give the same dict")
    sd, hp = ck["state_dict"], ck["hyper_parameters"]
    print(f"epoch {ck['epoch']}, global_step {ck['global_step']}, lightning {ck['pytorch-lightning_version']}, "
          f"state_dict {type(sd).__module__}.{type(sd).__name__} of {len(sd)} tensors")
    print("hyper_parameters:", hp)
    model = SurfaceEmbeddingModel(**hp)
    mine = model.state_dict()
    assert list(sd) == list(mine), "key order differs from SurfaceEmbeddingModel.state_dict()"
    result = model.load_state_dict(sd, strict=True)
    print(f"load_state_dict(strict=True): {result}; key order = the twin's state_dict() order")
    assert len(sd) == 242 + 30 * hp["n_objs"], len(sd)
    for k, v in sd.items():
        if k.endswith("num_batches_tracked"):
            assert v.dtype == torch.int64 and v.dim() == 0, (k, v.dtype, v.shape)
        else:
            assert v.dtype == torch.float32 and v.is_contiguous(), (k, v.dtype)
    same = [("cnn.layer0.0.weight", "cnn.base_model.conv1.weight"),
            ("cnn.layer1.1.0.bn1.running_var", "cnn.base_model.layer1.0.bn1.running_var"),
            ("cnn.layer4.0.downsample.1.num_batches_tracked",
             "cnn.base_model.layer4.0.downsample.1.num_batches_tracked")]
    for a, b in same:
        assert sd[a].untyped_storage().data_ptr() == sd[b].untyped_storage().data_ptr(), (a, b)
    n_params = sum(p.numel() for p in model.parameters())
    print(f"dtypes ok; encoder name sets share storages; {n_params} parameters (fc included)")
    if posemble:
        forward_check(path, model, hp, posemble, res)


def forward_check(path, model, hp, posemble, res):
    model.eval()
    g = np.random.default_rng(0)
    obj = hp["n_objs"] - 1
    x = g.normal(size=(3, res, res)).astype(np.float32)
    pts = g.uniform(-1, 1, size=(500, 3)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        np.save(os.path.join(d, "x.npy"), x)
        np.save(os.path.join(d, "pts.npy"), pts)
        run = lambda *a: subprocess.run([posemble, *a], check=True, capture_output=True, text=True)
        run("forward", "--weights", path, "--object-index", str(obj), "--input", os.path.join(d, "x.npy"),
            "--out", os.path.join(d, "fwd"))
        run("keys", "--weights", path, "--object-index", str(obj), "--points", os.path.join(d, "pts.npy"),
            "--out", os.path.join(d, "keys.npy"))
        mask = np.load(os.path.join(d, "fwd", "mask_logits.npy"))
        query = np.load(os.path.join(d, "fwd", "query.npy"))
        keys = np.load(os.path.join(d, "keys.npy"))
    with torch.no_grad():
        out = model.cnn(torch.from_numpy(x)[None], obj)[0].numpy()
        k = model.mlps[obj](torch.from_numpy(pts)).numpy()
    e_mask = rel_l2(mask, out[0])
    e_query = rel_l2(query, out[1:].transpose(1, 2, 0))
    e_keys = rel_l2(keys, k)
    print(f"posemble vs torch twin (object {obj}, {res}² crop): mask rel L2 {e_mask:.2e}, query {e_query:.2e}, "
          f"keys {e_keys:.2e}")
    assert max(e_mask, e_query, e_keys) < 1e-4, (e_mask, e_query, e_keys)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("ckpt", nargs="+")
    ap.add_argument("--posemble", help="posemble binary: also compare forward passes and keys")
    ap.add_argument("--res", type=int, default=64, help="crop side for the forward check (multiple of 32)")
    a = ap.parse_args()
    torch.manual_seed(0)
    for p in a.ckpt:
        check(p, a.posemble, a.res)
    print(f"ok: {len(a.ckpt)} file(s) (torch {torch.__version__})")


if __name__ == "__main__":
    sys.exit(main())
