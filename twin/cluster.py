"""A dask.distributed client on an existing scheduler (``--scheduler tcp://HOST:8786``), or one
line naming the address when nothing answers there."""
from __future__ import annotations

from twin.errors import RigTwinError

CONNECT_TIMEOUT_S = 10.0  # dask's own default is 30 s, then a traceback


def connect(address: str, timeout_s: float | None = None):
    """A ``dask.distributed.Client`` connected to the scheduler at ``address``; RigTwinError
    (exit code 2) naming the address when it cannot connect within ``timeout_s`` (default
    CONNECT_TIMEOUT_S)."""
    from dask.distributed import Client

    t = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    try:
        return Client(address, timeout=f"{t:g}s")
    except (OSError, ValueError, TypeError) as e:  # refused, timed out, unknown protocol, malformed address
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise RigTwinError(f"--scheduler {address}: cannot connect to a dask scheduler there ({msg})") from None
