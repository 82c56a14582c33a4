#!/usr/bin/env python3
"""Regenerates densenet121-parity-output.f32: torchvision's DenseNet-121 features (eval mode) on a
formula input with formula weights, so the Rust trunk can be checked against torchvision itself.
The same formulas are in policy/tests/networks.rs (`formula_value`). Needs torch and torchvision.

    python3 policy/tests/data/make_densenet_parity.py policy/tests/data
"""
import math
import struct
import sys

import torch
import torchvision


def formula_value(name: str, index: int, i: int, fan_in: int) -> float:
    s = math.sin(0.37 * i + 0.11 * index)
    if name.endswith("running_var"):
        return 1.0 + 0.5 * abs(s)
    if name.endswith("running_mean") or name.endswith("bias"):
        return 0.1 * s
    if ".norm" in name:  # batch-norm weight
        return 1.0 + 0.1 * s
    return s * math.sqrt(3.0 / fan_in)  # convolution weight, Kaiming-uniform-like scale


def main(out_dir: str) -> None:
    model = torchvision.models.densenet121(weights=None).eval()
    sd = model.state_dict()
    names = sorted(n for n in sd if n.startswith("features.") and not n.endswith("num_batches_tracked"))
    with torch.no_grad():
        for index, name in enumerate(names):
            t = sd[name]
            fan_in = int(t[0].numel()) if t.dim() > 1 else 1
            flat = [formula_value(name, index, i, fan_in) for i in range(t.numel())]
            t.copy_(torch.tensor(flat, dtype=torch.float64).view(t.shape).float())
        x = torch.tensor([math.sin(0.013 * i) for i in range(3 * 64 * 64)], dtype=torch.float64)
        x = x.float().view(1, 3, 64, 64)
        y = torch.relu(model.features(x)).flatten()
    with open(f"{out_dir}/densenet121-parity-output.f32", "wb") as f:
        f.write(struct.pack(f"<{y.numel()}f", *y.tolist()))
    print(f"{y.numel()} outputs, sum {float(y.sum()):.6f}", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
