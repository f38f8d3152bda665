"""The wire format between a robot and `lego-min serve`: openpi's, so `openpi-client` speaks it unchanged.

Every message is one binary websocket frame holding one msgpack map. numpy arrays travel as a map
{"__ndarray__": True, "data": raw bytes, "dtype": numpy dtype string, "shape": list} and numpy scalars as
{"__npgeneric__": True, "data": value, "dtype": ...} (openpi's `msgpack_numpy`). An error travels as a text
frame (openpi-client raises it as a RuntimeError); the connection stays open.

The conversation:
    server -> client  metadata (on connect): the policy's cameras, image size, C, K, units of state and action
    client -> server  {"type": "reset", ...}            -> {"type": "reset", "episode": n}
    client -> server  an observation (see OBSERVATION_KEYS; "type" may be left out, as openpi-client does)
    server -> client  {"actions": (K, A), "action": (A,), "step": t, "chunk_step": s, "visible": {camera: bool},
                       "server_timing": {...}}

A is the served body's action size (metadata "embodiment", "action_dim": the Panda's 8). A Panda's state
travels as openpi's DROID keys (7 joints, the finger opening); another body's as one array, STATE_KEY, in its
embodiment's order (lego_min.sim.embodiment; the H1-2's left hand: 12 numbers).

`action` is the one to execute at step t: action `t - chunk_step` of the chunk predicted at step
`chunk_step` (the open-loop schedule of chapter 5); `actions` is that whole chunk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

from lego_min.errors import UserError

# The observation a client sends every control step (the policy's history needs every step).
IMAGE_KEY = "observation/image/{camera}"  # uint8 (H, W, 3) RGB, the policy cameras at the served image size
MASK_KEY = "observation/mask/{camera}"  # bool or uint8 (H, W): the target object; optional if the server segments
JOINTS_KEY = "observation/joint_position"  # float (7,): arm joint positions, rad
GRIPPER_KEY = "observation/gripper_position"  # float (1,) or scalar: finger opening, metres (sum of both fingers)
STATE_KEY = "observation/state"  # float (S,): the whole state of a body other than the Panda, in its embodiment's order
MESSAGE_TYPES = ("reset", "infer")


class WireError(UserError):
    """A message that does not follow the protocol; the text names the field and what was expected."""


def pack_array(obj):
    """msgpack `default` hook: numpy arrays and scalars to openpi's maps; anything else unchanged."""
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise WireError(f"arrays of dtype {obj.dtype} cannot be sent; use numbers, booleans or bytes")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def unpack_array(obj: dict):
    """msgpack `object_hook`: openpi's maps back to numpy arrays and scalars."""
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=tuple(obj[b"shape"]))
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(message: dict) -> bytes:
    return msgpack.packb(message, default=pack_array)


def unpackb(data: bytes) -> dict:
    try:
        message = msgpack.unpackb(data, object_hook=unpack_array)
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as error:
        raise WireError(f"the frame is not a msgpack message in openpi's format ({error})") from error
    if not isinstance(message, dict):
        raise WireError(f"a message must be a map (dict), got {type(message).__name__}")
    return message


@dataclass(frozen=True)
class ObservationSpec:
    """What the served policy needs from every observation."""

    cameras: tuple[str, ...]
    image_size: int
    masks_required: bool  # False when the server segments the images itself
    embodiment: str = "panda"  # whose state comes: the Panda's as JOINTS_KEY + GRIPPER_KEY, another's as STATE_KEY
    state_dim: int = 8

    def parse(self, message: dict) -> tuple[dict, dict | None, np.ndarray]:
        """(rgb {camera: uint8 (H,W,3)}, mask {camera: bool (H,W)} or None, state float32 (S,)), or WireError."""
        size = self.image_size
        rgb, mask = {}, {}
        for camera in self.cameras:
            key = IMAGE_KEY.format(camera=camera)
            image = _array(message, key, f"uint8 ({size}, {size}, 3) RGB")
            if image.dtype != np.uint8:
                raise WireError(f"{key}: expected dtype uint8 (RGB 0-255), got {image.dtype}")
            if image.shape != (size, size, 3):
                raise WireError(f"{key}: expected shape ({size}, {size}, 3), got {image.shape}; "
                                f"resize the camera image to {size} px on the robot side")
            rgb[camera] = image
            key = MASK_KEY.format(camera=camera)
            if key not in message:
                if self.masks_required:
                    raise WireError(f"{key}: missing; this server takes the target's mask from the client "
                                    "(or start it with --segmenter color to segment on the server)")
                continue
            m = _array(message, key, f"bool ({size}, {size})")
            if m.size == 0:
                raise WireError(f"{key}: the mask array is empty; expected a bool ({size}, {size}) mask")
            if m.dtype not in (np.bool_, np.uint8) or m.shape != (size, size):
                raise WireError(f"{key}: expected a bool or uint8 ({size}, {size}) mask, got {m.dtype} {m.shape}")
            # an all-False mask is legal: the target is occluded or out of view in this camera, and DetPool then
            # gives its zero feature, as in training; the reply's "visible" says so
            mask[camera] = m.astype(bool)
        if self.embodiment != "panda":
            return rgb, (mask if mask else None), self._body_state(message)
        joints = _array(message, JOINTS_KEY, "7 floats (rad)")
        if joints.shape != (7,) or joints.dtype.kind not in "fi":
            raise WireError(f"{JOINTS_KEY}: expected 7 numbers (arm joints, rad), got dtype {joints.dtype} shape {joints.shape}")
        gripper = np.asarray(_value(message, GRIPPER_KEY, "1 float (finger opening, m)")).reshape(-1)
        if gripper.shape != (1,) or gripper.dtype.kind not in "fi":
            raise WireError(f"{GRIPPER_KEY}: expected one number (finger opening, m), got shape {gripper.shape}")
        state = np.concatenate([joints, gripper]).astype(np.float32)
        if not np.all(np.isfinite(state)):
            bad = [JOINTS_KEY if i < 7 else GRIPPER_KEY for i in np.flatnonzero(~np.isfinite(state))]
            raise WireError(f"{bad[0]}: NaN or infinite value; the robot state must be finite")
        return rgb, (mask if mask else None), state

    def _body_state(self, message: dict) -> np.ndarray:
        expected = f"{self.state_dim} floats, the {self.embodiment} state"
        if STATE_KEY not in message and JOINTS_KEY in message:
            raise WireError(f"{STATE_KEY}: missing; this server runs a {self.embodiment} policy, whose state travels as "
                            f"one array of {self.state_dim} numbers, not as a Panda's {JOINTS_KEY}")
        state = _array(message, STATE_KEY, expected)
        if state.shape != (self.state_dim,) or state.dtype.kind not in "fi":
            raise WireError(f"{STATE_KEY}: expected {expected}, got dtype {state.dtype} shape {state.shape}")
        if not np.all(np.isfinite(state)):
            raise WireError(f"{STATE_KEY}: NaN or infinite value; the robot state must be finite")
        return state.astype(np.float32)


def _value(message: dict, key: str, expected: str):
    if key not in message:
        raise WireError(f"{key}: missing; expected {expected}")
    return message[key]


def _array(message: dict, key: str, expected: str) -> np.ndarray:
    value = _value(message, key, expected)
    if not isinstance(value, np.ndarray):
        if isinstance(value, (list, tuple, int, float)) and not isinstance(value, bool):
            return np.asarray(value)
        raise WireError(f"{key}: expected {expected} as a numpy array, got {type(value).__name__}")
    return value


def message_type(message: dict) -> str:
    """'reset' or 'infer' (a message without "type" is an observation, as openpi-client sends it)."""
    kind = message.get("type", "infer")
    if isinstance(kind, bytes):
        kind = kind.decode(errors="replace")
    if kind not in MESSAGE_TYPES:
        raise WireError(f"type: unknown message type {kind!r}; expected one of {MESSAGE_TYPES}")
    return kind


def finite_positive_int(message: dict, key: str, default: int) -> int:
    value = message.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)) or not math.isfinite(value) \
            or int(value) != value or value < 1:
        raise WireError(f"{key}: expected a positive integer, got {value!r}")
    return int(value)
