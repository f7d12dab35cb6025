"""XLA CPU devices of this process: one per core, so that a batch is split over the cores.

JAX-free, and it must run before JAX starts its backend (importing jax-md does;
``import cdjax`` does not, its names load lazily): XLA reads ``XLA_FLAGS`` once.
"""

from __future__ import annotations

import os

#: The XLA flag that sets the number of host (CPU) devices.
DEVICE_FLAG = "--xla_force_host_platform_device_count"


def use_cpu_devices(n_devices: int | None = None) -> None:
    """``n_devices`` XLA CPU devices (default: one per core), unless ``XLA_FLAGS``
    already sets the number (the user's choice wins)."""
    n = n_devices or os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {DEVICE_FLAG}={n}".strip()
