"""Turning a user's device name into a torch device, with one clear error when it cannot be."""

from __future__ import annotations

from eventpose.errors import InputError


def torch_device(name):
    """``torch.device(name)``, or InputError for a name torch does not know or a GPU it lacks."""
    import torch

    if isinstance(name, torch.device):
        device = name
    else:
        try:
            device = torch.device(name)
        except (RuntimeError, TypeError):
            raise InputError("not a torch device (cpu, cuda, cuda:1, mps, ...)", value=name) from None
    available = {"cuda": torch.cuda.is_available, "mps": torch.backends.mps.is_available}.get(device.type)
    if available is not None and not available():
        raise InputError(f"no {device.type} device here", value=name)
    return device
