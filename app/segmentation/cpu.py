"""What the CPU offers the segmentation code (no Qt, no device state)."""

from __future__ import annotations

import functools

import torch


@functools.cache
def native_bf16() -> bool:
    """Whether oneDNN runs bfloat16 natively here (AVX-512 BF16 or AMX).

    Without it torch emulates bf16: on an AVX2-only CPU a mean-teacher step under bf16
    autocast took 43-52 s on one thread, against 2.1 s in float32 on two (session 15), so
    bf16 is used only where this holds.
    """
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch build without the probe: assume emulation
        return False
