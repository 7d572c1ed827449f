"""Export a PyTorch driver as TorchScript for mjdrive's benchmark.

    python examples/export_torchscript.py            # writes model.pt and model.json
    python examples/export_torchscript.py out/my.pt  # or a path of your choice
    bench run --condition new-town-weather --agent torchscript:model.pt

The signature mjdrive calls, batch 1 (README, "Learned drivers"):

    forward(images: uint8 [1, C, 88, 200], speed: float32 [1, 1] (m/s),
            command: int64 [1] (2 follow, 3 left, 4 right, 5 straight, 0 goal))
        -> float32 [1, 3]: steer in [-1, 1] (positive right), throttle, brake in [0, 1]

The channels are those the config lists, in order: rgb (3), active_depth (1, 0..255),
depth (1, metres; needs "dtype": "float32"), seg (1, class id). The config travels as
a JSON sidecar next to the file and as the module's `mjdrive_config()` method.
"""
import json
import os
import sys

import torch
from torch import nn

CONFIG = {"images": ["rgb", "active_depth"], "dtype": "uint8"}
CONFIG_JSON = json.dumps(CONFIG)


class TinyDriver(nn.Module):
    """A small conditional driver: a strided convolution, pooled features plus speed,
    one linear head per command branch (follow, left, right, straight)."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, 16, kernel_size=5, stride=4)
        self.heads = nn.ModuleList([nn.Linear(17, 3) for _ in range(4)])
        self.config_json: str = CONFIG_JSON

    def forward(self, images: torch.Tensor, speed: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.conv(images.float() / 255.0)).mean(dim=(2, 3))
        x = torch.cat([x, speed / 10.0], dim=1)
        outs = torch.stack([torch.tanh(h(x)) for h in self.heads], dim=1)  # [1, 4, 3]
        branch = (command - 2).clamp(0, 3)
        return outs[torch.arange(outs.shape[0]), branch]

    @torch.jit.export
    def mjdrive_config(self) -> str:
        return self.config_json


def main() -> None:
    path = sys.argv[1] if len(sys.argv) > 1 else "model.pt"
    channels = sum(3 if k == "rgb" else 1 for k in CONFIG["images"])
    torch.manual_seed(0)
    module = torch.jit.script(TinyDriver(channels).eval())
    out = module(torch.zeros(1, channels, 88, 200, dtype=torch.uint8), torch.zeros(1, 1), torch.tensor([2]))
    assert tuple(out.shape) == (1, 3), out.shape
    module.save(path)
    sidecar = os.path.splitext(path)[0] + ".json"
    with open(sidecar, "w") as f:
        json.dump(CONFIG, f)
    print(f"wrote {path} and {sidecar}")


if __name__ == "__main__":
    main()
