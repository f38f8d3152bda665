"""`lego-min serve`: one trained checkpoint (policy + frozen encoder) behind a websocket, in openpi's wire format.

The server owns everything that is the policy's business: the C-step history of an episode, the target's
mask when the robot sends none (a segmenter on the server), and the open-loop chunk schedule. The robot
side sends one observation per control step and executes the `action` it gets back. Bad input is answered
with an error that names the field; it never closes the connection or stops the server.

    lego-min serve --checkpoint data/policy/checkpoints/last --port 8000
    curl http://127.0.0.1:8000/healthz
"""

from __future__ import annotations

import asyncio
import http
import logging
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lego_min.deploy import wire
from lego_min.errors import UserError
from lego_min.paths import SHIPPED_POLICY

logger = logging.getLogger("lego_min.serve")

@dataclass
class ServeConfig:
    """Options of `lego-min serve`."""

    checkpoint: Path = SHIPPED_POLICY
    """policy checkpoint folder (config.json, model.safetensors, normalization.json); default: the shipped course policy"""
    encoder_checkpoint: Path | None = None
    """override the encoder checkpoint recorded in the policy's config.json"""
    host: str = "127.0.0.1"
    """interface to listen on; 0.0.0.0 to accept robots on the network"""
    port: int = 8000
    """TCP port (openpi's default is 8000); 0 picks a free one and prints it"""
    execute_steps: int = 8
    """actions of each chunk run open loop before the next chunk is used (a reset message may change it)"""
    segmenter: str = "client"
    """where the target's mask comes from: 'client' (sent with every observation), or 'color:<toy colour>'
    (a colour threshold on the server, for the single-colour toys on a real table)"""
    threads: int = 2
    """torch threads for inference"""


class PolicySession:
    """One robot's episode state: the policy's history lives in the runner, the chunk schedule here."""

    def __init__(self, runner, execute_steps: int, segmenter=None):
        from lego_min.policy.runner import runner_embodiment

        self.runner = runner
        self.segmenter = segmenter
        body = runner_embodiment(runner)
        self.spec = wire.ObservationSpec(tuple(runner.cameras), _image_size(runner), masks_required=segmenter is None,
                                         embodiment=body.name, state_dim=body.state_dim)
        self.execute_steps = execute_steps
        self.episode = -1
        self.step = 0
        self.chunk: np.ndarray | None = None
        self.chunk_step = 0

    def reset(self, message: dict) -> dict:
        execute_steps = wire.finite_positive_int(message, "execute_steps", self.execute_steps)
        chunk = self.runner.policy_config.chunk
        if execute_steps > chunk:
            raise wire.WireError(f"execute_steps: {execute_steps} is longer than the policy's chunk K = {chunk}")
        self.execute_steps = execute_steps
        self.runner.reset()
        self.episode += 1
        self.step, self.chunk, self.chunk_step = 0, None, 0
        return {"type": "reset", "episode": self.episode, "execute_steps": self.execute_steps}

    def infer(self, message: dict) -> dict:
        if self.episode < 0:  # openpi-client never sends a reset: its first observation starts an episode
            self.reset({})
        rgb, mask, state = self.spec.parse(message)  # raises WireError before anything changes
        if self.segmenter is not None:  # the server segments every camera the client sent no mask for
            mask = {camera: (mask or {}).get(camera, None) for camera in self.spec.cameras}
            mask = {camera: m if m is not None else self.segmenter(rgb[camera]) for camera, m in mask.items()}
        t0 = time.perf_counter()
        features = self.runner.encode(rgb, mask)  # every frame: the history must be consecutive, as in training
        if self.step % self.execute_steps == 0 or self.chunk is None:  # a new chunk starts: predict only now
            self.chunk, self.chunk_step = self.runner.act_features(features, state), self.step
        else:
            self.runner.observe_features(features, state)
        infer_ms = 1000 * (time.perf_counter() - t0)
        action = self.chunk[self.step - self.chunk_step]
        reply = {"actions": self.chunk, "action": action, "step": self.step, "chunk_step": self.chunk_step,
                 "episode": self.episode,
                 "visible": {camera: bool(m.any()) for camera, m in mask.items()}, "server_timing": {"infer_ms": infer_ms}}
        self.step += 1
        return reply


def _image_size(runner) -> int:
    return int(runner.config.get("features", {}).get("image_size") or 128)


def server_metadata(runner, checkpoint: Path, execute_steps: int, segmenter) -> dict:
    """What a client learns on connect: enough to build observations and read actions without our code."""
    from lego_min.policy.checkpoint import weights_digest
    from lego_min.policy.runner import runner_embodiment

    cameras = list(runner.cameras)
    size = _image_size(runner)
    body = runner_embodiment(runner)
    return {
        "server": "lego-min", "protocol": 1, "checkpoint": str(checkpoint), "weights": weights_digest(Path(checkpoint)),
        "pooling": runner.config.get("features", {}).get("pooling"),
        "cameras": cameras, "image_size": size,
        "history": runner.policy_config.history, "chunk": runner.policy_config.chunk, "execute_steps": execute_steps,
        "masks": "server" if segmenter is not None else "client",
        "observation_keys": {
            **{wire.IMAGE_KEY.format(camera=c): f"uint8 ({size}, {size}, 3) RGB" for c in cameras},
            **{wire.MASK_KEY.format(camera=c): f"bool ({size}, {size}) target mask"
               + (" (optional: the server segments)" if segmenter is not None else "") for c in cameras},
            **({wire.JOINTS_KEY: "float (7,) rad", wire.GRIPPER_KEY: "float (1,) finger opening, m"} if body.name == "panda"
               else {wire.STATE_KEY: f"float ({body.state_dim},) {body.state_units}"}),
        },
        "embodiment": body.name, "state_dim": body.state_dim, "action_dim": body.action_dim,
        "state": body.state_units, "action": body.action_units,
        "needs_simulator_cameras": bool(getattr(getattr(runner, "codec", None), "needs_simulator_cameras", False)),
    }


def _health_check(connection, request):
    """GET /healthz answers 200 OK (for load balancers and `curl`); every other path goes on to the websocket."""
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


class PolicyServer:
    """Serves a PolicySession per connection, one robot at a time (a second one is told the server is busy)."""

    def __init__(self, runner, checkpoint: Path, execute_steps: int = 8, segmenter=None):
        self.runner = runner
        self.execute_steps = execute_steps
        self.segmenter = segmenter
        self.metadata = server_metadata(runner, checkpoint, execute_steps, segmenter)
        self._one_robot = asyncio.Lock()  # held by the connected robot's handler
        self.port: int | None = None

    async def handle(self, websocket) -> None:
        import websockets

        try:  # a robot that just hung up may still be closing: give it a second
            await asyncio.wait_for(self._one_robot.acquire(), timeout=1.0)
        except TimeoutError:
            await websocket.send("error: the server is busy with another robot; one connection at a time")
            await websocket.close()
            return
        session = PolicySession(self.runner, self.execute_steps, self.segmenter)
        logger.info("robot connected from %s", websocket.remote_address)
        try:
            await websocket.send(wire.packb(self.metadata))
            async for frame in websocket:
                t0 = time.perf_counter()
                try:
                    if isinstance(frame, str):
                        raise wire.WireError("expected a binary msgpack frame, got a text frame")
                    message = wire.unpackb(frame)
                    kind = wire.message_type(message)
                    # inference is a blocking torch call: run it off the event loop so /healthz stays live
                    reply = await asyncio.to_thread(session.reset if kind == "reset" else session.infer, message)
                except wire.WireError as error:
                    await websocket.send(f"error: {error}")
                    continue
                except Exception:  # a bug, not bad input: say so with the traceback, then close as openpi does
                    # (1011): the session's image and state histories may be out of step and must not serve again
                    logger.exception("inference failed")
                    await websocket.send(f"internal error (a bug in lego-min, please report it):\n{traceback.format_exc()}")
                    await websocket.close(code=1011, reason="internal error")
                    return
                reply.setdefault("server_timing", {})["total_ms"] = 1000 * (time.perf_counter() - t0)
                await websocket.send(wire.packb(reply))
        except websockets.ConnectionClosed:
            pass
        finally:
            self._one_robot.release()
            logger.info("robot disconnected")

    async def serve(self, host: str, port: int, ready: asyncio.Event | None = None, stop: asyncio.Event | None = None):
        from websockets.asyncio.server import serve

        async with serve(self.handle, host, port, compression=None, max_size=None, process_request=_health_check) as server:
            self.port = server.sockets[0].getsockname()[1]
            if ready is not None:
                ready.set()
            await (stop.wait() if stop is not None else asyncio.Future())


def warm_up(runner) -> None:
    """One inference on blank inputs so the first robot step does not pay for torch's first call."""
    size = _image_size(runner)
    rgb = {c: np.zeros((size, size, 3), np.uint8) for c in runner.cameras}
    mask = {c: np.ones((size, size), bool) for c in runner.cameras}
    runner.act_features(runner.encode(rgb, mask), np.zeros(runner.state_dim, np.float32))
    runner.reset()


def segmenter_from_name(name: str):
    """None for 'client' (masks come with the observation), else a lego_min.vision.masks source."""
    if name == "client":
        return None
    if name.startswith("color:"):
        from lego_min.vision.masks import mask_source_from_name

        return mask_source_from_name(name)
    raise UserError(f"--segmenter {name!r}: use 'client' or 'color:<toy colour>' (blue, red, green, yellow)")


def run_serve(argv: list[str], prog: str) -> int:
    import tyro

    config = tyro.cli(ServeConfig, args=argv, prog=prog)
    import torch

    from lego_min.policy.runner import load_policy_runner

    if not (Path(config.checkpoint) / "config.json").exists():
        raise FileNotFoundError(f"--checkpoint {config.checkpoint}: no config.json there; pass a policy checkpoint "
                                "folder such as <train out>/checkpoints/last")
    if config.execute_steps < 1:
        raise UserError(f"--execute-steps must be at least 1, got {config.execute_steps}")
    segmenter = segmenter_from_name(config.segmenter)
    torch.set_num_threads(config.threads)
    runner = load_policy_runner(Path(config.checkpoint), config.encoder_checkpoint)
    if config.execute_steps > runner.policy_config.chunk:
        raise UserError(f"--execute-steps {config.execute_steps} is longer than the policy's chunk K = {runner.policy_config.chunk}")
    if hasattr(runner.encoder, "bind"):
        raise UserError("the oracle policy reads the simulator's object state and cannot be served to a robot; "
                         "serve a policy trained on camera features")
    warm_up(runner)
    server = PolicyServer(runner, Path(config.checkpoint), config.execute_steps, segmenter)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(server.serve(config.host, config.port, ready))
        waiting = asyncio.create_task(ready.wait())
        await asyncio.wait({task, waiting}, return_when=asyncio.FIRST_COMPLETED)
        if task.done():  # the server stopped before it was ready: most often the port is taken
            waiting.cancel()
            try:
                task.result()
            except OSError as error:
                raise UserError(f"cannot listen on {config.host}:{config.port} ({error.strerror or error}): another "
                                "program (an earlier `lego-min serve`?) holds the port; stop it or pass --port N") from None
        # one line a script can wait for: the address to connect to
        print(f"serving {config.checkpoint} on ws://{config.host}:{server.port} (health: http://{config.host}:{server.port}/healthz)",
              flush=True)
        await task

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        print("stopped", flush=True)
    return 0
