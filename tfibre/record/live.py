"""The live connection: where a Rerun viewer listens, and whether it does."""

from __future__ import annotations

import socket
from urllib.parse import urlsplit

from .layout import RecordingError

DEFAULT_LIVE_URL = "rerun+http://127.0.0.1:9876/proxy"   # the Rerun viewer's default gRPC URL


def live_url(address: str | None = None) -> str:
    """The gRPC URL for `--live [ADDRESS]`.

    None: the viewer's default on this machine (DEFAULT_LIVE_URL); PORT: that
    port on 127.0.0.1; HOST:PORT; or a full `rerun+http://HOST:PORT/proxy`
    (also `rerun://`, `rerun+https://`) URL. ValueError if malformed.
    """
    if address is None or address == "":
        return DEFAULT_LIVE_URL
    text = address.strip()
    if text.isdigit():
        text = f"127.0.0.1:{text}"
    if "://" not in text:
        text = f"rerun+http://{text}"
    parts = urlsplit(text)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https"):
        raise ValueError(f"--live {address}: the scheme must be rerun+http://, rerun+https:// "
                         f"or rerun:// (e.g. rerun+http://127.0.0.1:9876/proxy)")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536:
        raise ValueError(f"--live {address}: expected HOST:PORT or rerun+http://HOST:PORT/proxy")
    path = parts.path if parts.path not in ("", "/") else "/proxy"
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"{parts.scheme}://{host}:{port}{path}"


def check_live(url: str, timeout: float = 2.0) -> None:
    """Raise RecordingError unless something accepts TCP connections at `url`'s host and port.

    (The SDK would otherwise wait for a viewer and drop the data.)
    """
    parts = urlsplit(url)
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout):
            pass
    except OSError as error:
        raise RecordingError(
            f"--live: no Rerun viewer is listening at {url} ({error.strerror or error}); "
            f"start one on this machine with `rerun --bind 127.0.0.1`, or pass --live ADDRESS"
        ) from None


