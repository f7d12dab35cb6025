"""Running a test's code on several XLA host devices: the device count is fixed when JAX
starts its backend, so the code runs in a fresh interpreter with ``XLA_FLAGS`` set."""

from __future__ import annotations

import json
import os
import subprocess
import sys


def run_on_cpu_devices(code: str, n_devices: int = 2, timeout: int = 600) -> dict:
    """Run ``code`` in a subprocess with ``n_devices`` CPU devices; it must print one JSON
    object as its last line, which is returned.  A failure shows the end of its stderr."""
    env = dict(
        os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}", JAX_PLATFORMS="cpu"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])
