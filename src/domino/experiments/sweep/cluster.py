"""Ray for ``domino sweep``: reaching a cluster (failing in seconds for an unreachable address), starting an
embedded local Ray, and the cores and processes of this machine. ``ray`` is imported where it is used: a heavy
import the rest of the sweep (and ``domino sweep --help``) does not need."""

from __future__ import annotations

import logging
import os
import socket
import time
from pathlib import Path


class RayConnectionError(ValueError):
    """The Ray cluster given by ``--address`` cannot be reached (a user error: one line, exit 2)."""

_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS


def _quiet_ray_env() -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0 the legacy reporter prints nothing
    os.environ.setdefault("TUNE_PRINT_ALL_TRIAL_ERRORS", "0")  # our callback prints one line; the traceback is in error.txt
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "1000")


def _check_reachable(address: str, timeout: float = 3.0) -> None:
    """Fail in seconds, not minutes (Ray retries an unreachable GCS for ~10 min), for ``host:port`` addresses."""
    if address in ("auto", "local"):
        return
    host_port = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = host_port.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayConnectionError(f"cannot reach Ray cluster at {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379), "
                                 f"ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as conn:
            speaks_grpc = _answers_http2(conn, timeout)
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise RayConnectionError(f"cannot reach Ray cluster at {address}: {reason}") from None
    if not speaks_grpc:
        raise RayConnectionError(f"cannot reach Ray cluster at {address}: the port accepts TCP connections but gave no "
                                 f"gRPC (HTTP/2) answer within {timeout:g} s, so it is no Ray GCS or Ray client server")


def _answers_http2(conn: socket.socket, timeout: float) -> bool:
    """Whether the server on ``conn`` speaks HTTP/2, as every gRPC server (Ray's GCS and client server) does: its
    first frame after the client preface is a SETTINGS frame (type 0x4 at byte 3 of the 9-byte frame header)."""
    conn.settimeout(timeout)
    try:
        conn.sendall(_HTTP2_PREFACE)
        head = b""
        deadline = time.monotonic() + timeout
        while len(head) < 9 and time.monotonic() < deadline:
            chunk = conn.recv(9 - len(head))
            if not chunk:
                break
            head += chunk
    except OSError:
        return False
    return len(head) == 9 and head[3] == 0x04


def _cores() -> int:
    """CPU cores this process may use (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def start_ray(address: str | None, num_cpus: int | None = None) -> bool:
    """Connect to ``address`` or start an embedded local Ray (``num_cpus`` default: this machine's cores);
    True when this call started it (then the caller shuts it down)."""
    _quiet_ray_env()
    import ray  # heavy and optional: imported after the environment that quiets it is set

    if ray.is_initialized():
        return False
    common = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                  configure_logging=True)
    if address:
        _check_reachable(address)
        # A port that accepts TCP but is no Ray GCS: give up after ~5 connection attempts, not 20, quietly.
        os.environ.setdefault("RAY_gcs_server_port_wait_time_s", "5")
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, TimeoutError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RayConnectionError(f"cannot reach Ray cluster at {address}: {first}") from None
        return True
    # Ray raises each worker's niceness by 15 (capped at 19): beside any other job a trial got a fraction of the
    # CPU its own `domino train` would. Trials run at the sweep's niceness (`nice domino sweep` to lower both).
    os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(address="local", num_cpus=num_cpus or _cores(), **common)
    return True


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[-1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: fall back to a signal probe
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
