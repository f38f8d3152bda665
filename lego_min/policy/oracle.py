"""The oracle rung: the same policy and data, with the camera features replaced by the object's true state.

It answers one question before any vision work: how well can the demos, the action representation and the
training do if the policy *knew* where the object is and how big it is? If the oracle grasps far below
90 %, the bottleneck is not the encoder. Nothing here is for deployment: a real robot has no such input.

The oracle "feature" of a frame is a Fourier encoding (sin, cos at 6 octaves) of 8 numbers: the object's
centre of mass (x, y, z, world frame = robot frame up to a fixed shift), the extents of its world-aligned
bounding box, and the direction of its footprint's long axis as e (cos 2θ, sin 2θ) (a footprint turned by π is
the same; e is the elongation, 0 for a round footprint whose axis is undefined). Every (sin, cos) pair has norm 1, so the policy's per-camera LayerNorm keeps the information.

Training reads it from the demos' recorded env states (`OracleFeatures`, a FeatureSource); evaluation reads
it from the live env (`OracleEncoder`, bound to the env by the evaluation worker).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import torch

from lego_min.errors import UserError

ORACLE_POOLING = "oracle"
OCTAVES = 6  # default number of octaves; high ones let the policy tell toys apart (and memorise them)
SCALE_M = 0.5  # metres mapped to 1 before encoding: positions and sizes lie well inside +-0.5 m
N_VALUES = 8
ORACLE_CAMERAS = ("left",)  # one stand-in "camera"; its image is rendered but never read


def oracle_dim(octaves: int = OCTAVES) -> int:
    """Width of the encoding: a (sin, cos) pair per value and octave."""
    return N_VALUES * octaves * 2


ORACLE_DIM = oracle_dim()


def object_state_vector(pose_matrix: np.ndarray, mesh_vertices: np.ndarray, com_local: np.ndarray) -> np.ndarray:
    """(8,) centre of mass (3), world AABB extents (3), footprint axis e (cos 2θ, sin 2θ) for one object pose, with
    e in [0, 1] the footprint's elongation."""
    rotation, translation = pose_matrix[:3, :3], pose_matrix[:3, 3]
    points = mesh_vertices @ rotation.T + translation
    com = rotation @ com_local + translation
    extents = points.max(axis=0) - points.min(axis=0)
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    eigenvalues, eigenvectors = np.linalg.eigh(xy.T @ xy)
    axis = eigenvectors[:, np.argmax(eigenvalues)]
    theta = np.arctan2(axis[1], axis[0])
    # A round or square footprint has no long axis: its eigenvectors, and so θ, flip with rounding noise (the
    # training side's float64 pose against the live env's float32 one gave opposite axes on the same frame).
    # Weighting by the elongation (0 for round, -> 1 for a stick) makes the value continuous in the pose.
    elongation = (eigenvalues.max() - eigenvalues.min()) / max(float(eigenvalues.sum()), 1e-12)
    axis_code = elongation * np.array([np.cos(2 * theta), np.sin(2 * theta)])
    return np.concatenate([com, extents, axis_code]).astype(np.float32)


def encode_state_vector(values: np.ndarray, octaves: int = OCTAVES) -> np.ndarray:
    """(..., 8) -> (..., oracle_dim(octaves)): sin and cos of pi * 2^k * v at k = 0..octaves-1 (metres / SCALE_M)."""
    if octaves < 1:
        raise UserError(f"the oracle needs at least one octave, got {octaves}")
    values = np.asarray(values, dtype=np.float32).copy()
    if values.shape[-1:] != (N_VALUES,):
        raise UserError(f"the oracle encodes {N_VALUES} values per frame (centre of mass, extents, axis), got shape {values.shape}")
    values[..., :6] /= SCALE_M
    phases = np.pi * values[..., :, None] * (2.0 ** np.arange(octaves, dtype=np.float32))
    return np.concatenate([np.sin(phases), np.cos(phases)], axis=-1).reshape(*values.shape[:-1], oracle_dim(octaves))


@functools.lru_cache(maxsize=64)
def object_vertices_and_com(spec_json: str) -> tuple[np.ndarray, np.ndarray]:
    """Mesh vertices and centre of mass (object frame) of an ObjectSpec given as sorted JSON, built once per object."""
    from lego_min.sim.objects import ObjectSpec, object_geometry

    geometry = object_geometry(ObjectSpec.from_dict(json.loads(spec_json)))
    return np.asarray(geometry.mesh.vertices), np.asarray(geometry.center_mass)


def raw_pose_matrix(raw_pose: np.ndarray) -> np.ndarray:
    """ManiSkill's raw pose (x, y, z, qw, qx, qy, qz, ...) -> 4x4."""
    from transforms3d.quaternions import quat2mat

    matrix = np.eye(4)
    matrix[:3, :3] = quat2mat(np.asarray(raw_pose[3:7], dtype=np.float64))
    matrix[:3, 3] = raw_pose[:3]
    return matrix


class OracleFeatures:
    """FeatureSource over a demo dataset: state and action from a feature cache, 'features' from the true object.

    features (T, 1, oracle_dim(octaves)): frame t uses env state t, the state the policy's observation t was rendered in.
    """

    def __init__(self, cache, dataset_dir: Path | None = None, octaves: int = OCTAVES):
        from lego_min.sim.recording import read_json

        self.cache = cache
        self.dataset_dir = Path(dataset_dir) if dataset_dir else Path(cache.path).parent.parent
        self.path = None
        self.octaves = octaves
        self.meta = {"pooling": ORACLE_POOLING, "oracle_octaves": octaves, "cameras": list(ORACLE_CAMERAS), "dataset": str(self.dataset_dir),
                     "image_size": cache.meta.get("spec", {}).get("image_size") if hasattr(cache, "meta") else None}
        records = read_json(self.dataset_dir / "trajectories.json")["episodes"]
        self._objects = {str(r["episode_id"]): r["env_kwargs"]["obj"] for r in records}

    @property
    def episode_ids(self) -> list:
        return list(self.cache.episode_ids)

    def load_episode(self, episode_id) -> dict:
        from lego_min.sim.recording import read_trajectory

        episode = dict(self.cache.load_episode(episode_id))
        episode.pop("features", None)
        episode.pop("tokens", None)
        T = len(episode["state"])
        trajectory = read_trajectory(self.dataset_dir, int(str(episode_id)))
        poses = np.asarray(trajectory["env_states"]["actors"]["target"])[:T, :7]
        vertices, com_local = object_vertices_and_com(json.dumps(self._objects[str(episode_id)], sort_keys=True))
        values = np.stack([object_state_vector(raw_pose_matrix(p), vertices, com_local) for p in poses])
        episode["features"] = encode_state_vector(values, self.octaves)[:, None, :]
        return episode


class OracleEncoder:
    """The evaluation side: reads the live env's object instead of the images. `bind(env)` before each episode."""

    pooling = ORACLE_POOLING

    def __init__(self, octaves: int = OCTAVES):
        self._env = None
        self._spec_key = (None, None)  # (the env's ObjectSpec, its JSON key): the key is made once per object
        self.octaves = octaves
        self.dim = oracle_dim(octaves)

    def bind(self, env) -> None:
        self._env = env.unwrapped

    def eval(self):
        return self

    def __call__(self, images, masks) -> torch.Tensor:
        if self._env is None:
            raise RuntimeError("OracleEncoder reads the simulator: call bind(env) before the episode")
        base = self._env
        if self._spec_key[0] is not base.obj_spec:  # called every control step: serialise only a new object
            self._spec_key = (base.obj_spec, json.dumps(base.obj_spec.to_dict(), sort_keys=True))
        vertices, com_local = object_vertices_and_com(self._spec_key[1])
        values = object_state_vector(base.obj.pose.sp.to_transformation_matrix(), vertices, com_local)
        return torch.from_numpy(encode_state_vector(values, self.octaves)[None])
