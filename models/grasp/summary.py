"""Layer tables, parameter counts and multiply-add counts of the grasp networks."""
from __future__ import annotations

import torch
from torch import nn


def count_macs(model: nn.Module, shape=(1, 1, 300, 300)) -> dict[str, int]:
    """Multiply-adds per image of every convolution (and batch norm, one per element), by module name.

    FLOPs are about twice the multiply-adds; pooling, ReLU and upsampling are not counted.
    """
    macs: dict[str, int] = {}
    names = {m: n for n, m in model.named_modules()}

    def hook(module, inputs, output):
        if isinstance(module, nn.Conv2d):
            k = module.kernel_size[0] * module.kernel_size[1] * module.in_channels // module.groups
            macs[names[module]] = int(output.numel() // output.shape[0] * k)
        elif isinstance(module, nn.ConvTranspose2d):
            # every input pixel scatters a kernel into every output channel
            x = inputs[0]
            k = module.kernel_size[0] * module.kernel_size[1] * module.out_channels // module.groups
            macs[names[module]] = int(x.numel() // x.shape[0] * k)
        elif isinstance(module, nn.BatchNorm2d):
            macs[names[module]] = int(output.numel() // output.shape[0])

    handles = [m.register_forward_hook(hook) for m in model.modules()
               if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.BatchNorm2d))]
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(torch.zeros(shape))
    model.train(was_training)
    for h in handles:
        h.remove()
    return macs


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def layer_table(model: nn.Module, shape=(1, 1, 300, 300)) -> list[tuple[str, str, tuple, int]]:
    """(name, layer type, output shape, parameters) for every leaf module, in call order."""
    rows = []

    def hook(module, inputs, output):
        params = sum(p.numel() for p in module.parameters(recurse=False))
        rows.append((names[module], type(module).__name__, tuple(output.shape[1:]), params))

    names = {m: n for n, m in model.named_modules()}
    leaves = [m for m in model.modules() if not list(m.children())]
    handles = [m.register_forward_hook(hook) for m in leaves]
    model.eval()
    with torch.no_grad():
        model(torch.zeros(shape))
    for h in handles:
        h.remove()
    return rows
