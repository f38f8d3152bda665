"""The robot side's connection to `lego-min serve` (openpi's `WebsocketClientPolicy` works too; this one adds
reset messages, a reply deadline for the watchdog, and error replies raised as ServerError)."""

from __future__ import annotations

import contextlib
import time

import numpy as np

from lego_min.errors import UserError
from lego_min.deploy import wire


class ServerError(RuntimeError):
    """The server answered with an error (bad input named by field, or an internal error)."""


class ServerBusy(ServerError, UserError):
    """The server serves another robot; one connection at a time."""


class ServerUnavailable(UserError, ConnectionError):
    """No server answers at the address (none started, the wrong port, or still loading past the wait)."""


class ConnectionLost(ConnectionError):
    """The connection closed (the server stopped or crashed, the network went) while a request was open."""


class LateReply(TimeoutError):
    """No answer within the deadline; the late answer is discarded when it comes."""


class PolicyClient:
    def __init__(self, url: str, connect_timeout: float = 5.0):
        """Connect, retrying for `connect_timeout` seconds (a server may still be loading its checkpoint)."""
        from websockets.sync.client import connect

        if not url.startswith(("ws://", "wss://")):
            raise UserError(f"--server {url!r}: expected a websocket address such as ws://127.0.0.1:8000")
        self.url = url
        deadline = time.monotonic() + connect_timeout
        self._stack = contextlib.ExitStack()
        while True:
            try:
                self._ws = self._stack.enter_context(
                    connect(url, compression=None, max_size=None, open_timeout=max(1.0, min(5.0, connect_timeout))))
                break
            except (OSError, TimeoutError):  # ConnectionRefusedError is an OSError
                if time.monotonic() > deadline:
                    raise ServerUnavailable(
                        f"no policy server answers at {url} (waited {connect_timeout:.0f} s): start one with `lego-min "
                        "serve --checkpoint CKPT`, check --server's host and port, or wait longer with "
                        "--connect-timeout SECONDS") from None
                time.sleep(0.25)
        try:
            frame = self._ws.recv()
        except Exception as error:  # websockets.ConnectionClosed and friends
            self.close()
            raise ServerUnavailable(f"the policy server at {url} closed the connection before its metadata ({error}): "
                                    "check its log, then start it again") from None
        if isinstance(frame, str) and "busy" in frame:
            self.close()
            raise ServerBusy(f"the policy server at {url} is serving another robot (one at a time): stop that robot's "
                             "`lego-min deploy`, or start another server with `lego-min serve --port N`")
        self.metadata = self._decode(frame)
        self._pending = 0  # requests whose replies came too late and must be skipped

    def _decode(self, frame) -> dict:
        if isinstance(frame, str):
            raise ServerError(frame)
        return wire.unpackb(frame)

    def _request(self, message: dict, timeout: float | None) -> dict:
        from websockets.exceptions import ConnectionClosed

        try:
            while self._pending:  # drop the answers that missed their deadline
                self._ws.recv()
                self._pending -= 1
            self._ws.send(wire.packb(message))
            try:
                frame = self._ws.recv(timeout=timeout)
            except TimeoutError:
                self._pending += 1
                raise LateReply(f"the server did not answer within {timeout:.3f} s") from None
        except LateReply:
            raise
        except (ConnectionClosed, OSError) as error:  # OSError: the socket itself failed
            raise ConnectionLost(f"the connection to the policy server at {self.url} closed ({error})") from None
        return self._decode(frame)

    def reset(self, execute_steps: int | None = None, timeout: float | None = 30.0) -> dict:
        message = {"type": "reset"}
        if execute_steps is not None:
            message["execute_steps"] = int(execute_steps)
        return self._request(message, timeout)

    def infer(self, rgb: dict, state: np.ndarray, mask: dict | None = None, timeout: float | None = None) -> dict:
        """One control step: the policy cameras' images (and masks), the body's state -> the server's reply.

        A Panda's 8 numbers go as openpi's DROID keys; another body's state (metadata "embodiment") as one array."""
        state = np.asarray(state, dtype=np.float32)
        message = {wire.IMAGE_KEY.format(camera=c): np.ascontiguousarray(image) for c, image in rgb.items()}
        for c, m in (mask or {}).items():
            message[wire.MASK_KEY.format(camera=c)] = np.ascontiguousarray(m, dtype=bool)
        if self.metadata.get("embodiment", "panda") == "panda":
            message[wire.JOINTS_KEY] = state[:7]
            message[wire.GRIPPER_KEY] = state[7:8]
        else:
            message[wire.STATE_KEY] = state
        return self._request(message, timeout)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
