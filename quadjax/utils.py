"""Small helpers every layer may use: atomic file writes (a crash or SIGKILL mid-write
never leaves a half file) and the one-line machine description printed beside figures.

Nothing here imports JAX at import time (`quadjax.inference` runs without it)."""

from __future__ import annotations

import os
import platform
import tempfile
from pathlib import Path

__all__ = ["atomic_write_bytes", "machine_description"]


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to a temporary file beside `path`, fsync it, then rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give the file open()'s usual mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def machine_description() -> str:
    """One line naming the CPU, cores, memory, JAX version and device."""
    import jax  # here, not at the top: the NumPy runtime imports this module without JAX

    cpu = platform.processor() or platform.machine()
    try:
        info = dict(line.split(":", 1) for line in Path("/proc/cpuinfo").read_text().split("\n\n")[0].splitlines()
                    if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        cpu = info.get("model name", cpu)
        # Two CPUs of one model name can differ (an AMD EPYC of family 25 has AVX2, one of family 26
        # AVX-512), and with them the speed and the last bits of a float sum: name which one.
        flags = set(info.get("flags", "").split())
        isa = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else ""
        detail = [f"family {info['cpu family']} model {info.get('model', '?')}"] if "cpu family" in info else []
        detail += [isa] if isa else []
        if detail:
            cpu += f" ({', '.join(detail)})"
    except (OSError, ValueError):
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    dev = jax.devices()[0]
    return (f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, "
            f"JAX {jax.__version__} on {dev.platform} ({dev.device_kind})")
