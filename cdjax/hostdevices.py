"""The devices of this process: one XLA CPU device per core (so that a batch is split over
the cores), and the processes of a run split over machines (``jax.distributed``).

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


def join_processes(coordinator: str, n_processes: int, process_id: int) -> None:
    """Join the ``jax.distributed`` run of ``n_processes`` processes whose process 0 listens
    at ``coordinator`` (HOST:PORT), with CPU collectives over gloo; before anything starts
    JAX's backend."""
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=n_processes, process_id=process_id)
