#!/usr/bin/env python3
"""Export torchvision's DenseNet-121 ImageNet weights for OPG's `densenet121` trunk.

OPG loads the trunk from a safetensors file in torchvision's layout: the `features.*` tensors
of `torchvision.models.densenet121` (conv0, norm0, denseblock1-4, transition1-3, norm5),
without the `num_batches_tracked` counters and without the classifier. Point
`network.pretrained` at the file (see configs/paper.toml).

Needs torch, torchvision and safetensors (`pip install torch==2.11.0 torchvision==0.26.0
safetensors`) and, for the ImageNet weights, network access once (torchvision downloads them
into its cache). Usage:

    python3 ops/scripts/export_densenet121.py densenet121-imagenet.safetensors
    python3 ops/scripts/export_densenet121.py --random layout.safetensors   # no download
    python3 ops/scripts/export_densenet121.py --list                         # names and shapes
"""

import argparse
import sys


def features_state_dict(random_init: bool):
    import torchvision

    weights = None if random_init else torchvision.models.DenseNet121_Weights.IMAGENET1K_V1
    model = torchvision.models.densenet121(weights=weights)
    out = {}
    for name, tensor in model.state_dict().items():
        if not name.startswith("features.") or name.endswith(".num_batches_tracked"):
            continue
        out[name] = tensor.detach().float().contiguous()
    return out, ("random" if random_init else "IMAGENET1K_V1")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", nargs="?", help="safetensors file to write")
    parser.add_argument("--random", action="store_true",
                        help="random initialisation instead of ImageNet (no download)")
    parser.add_argument("--list", action="store_true",
                        help="print `name shape` lines of the layout and exit")
    args = parser.parse_args()
    tensors, source = features_state_dict(args.random or args.list)
    if args.list:
        for name, t in sorted(tensors.items()):
            print(name, "x".join(str(d) for d in t.shape))
        return 0
    if not args.output:
        parser.error("give an output file (or --list)")
    from safetensors.torch import save_file

    save_file(tensors, args.output, metadata={
        "opg.layout": "torchvision.densenet121.features",
        "opg.weights": source,
    })
    print(f"wrote {len(tensors)} tensors ({source}) to {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
