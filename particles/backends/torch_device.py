"""What the torch backend runs on, for a run's provenance (imports torch when called only)."""

from __future__ import annotations


def device_description(device, cpu_model):
    """(name of ``device``: the CUDA device's name, else ``cpu_model``, torch's intra-op threads)."""
    import torch

    name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_model
    return name, int(torch.get_num_threads())
