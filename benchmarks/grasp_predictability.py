"""How predictable is a demo's grasp from what a policy can see? (issue 9, a ladder rung)

The oracle rung gives the policy the object's true centre of mass, extents and footprint axis, yet it grasps
only a quarter of the validation toys and its wrist ends up 0.6-0.8 rad off the demos'. If the demos' grasp
(where the hand closes, how the wrist is turned) is not a function of that state, no policy can imitate it
and an L1 regressor lands between the answers. This script measures, per demo (first frame, object at rest):

- the grasp centre's horizontal offset from the centre of mass (cm);
- the closing axis' angle to the footprint's short axis, modulo pi (degrees), with the footprint's anisotropy
  (1 - minor / major spread): a grasp across an elongated footprint is predictable from its axis;
- for round footprints, the closing axis' angle to the rest pose's closing axis (world y), the choice that turns
  the wrist least;
- a nearest-neighbour predictor (training demos -> validation demos, in the oracle's state space) of the
  closing yaw: its median error says how much of the wrist angle the state decides;
- the approach's tilt from straight down, and how well a small MLP fitted on the training demos predicts the
  arm's joint targets at the grasp (the first closing command) of the validation demos from the object's
  state, as the TCP distance (cm, forward kinematics) between predicted and demonstrated joints, for all
  demos and for the top-down ones (tilt < 10 degrees): the part of the oracle's error that is the data's;
  horizontally, beside the same MLP asked for the TCP position and the centre of mass plus a constant offset.

    python benchmarks/grasp_predictability.py --demos data/runs/course-best/demos --val data/runs/course-best/val-demos \
        --out results/ladder/grasp-predictability-course-best.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import torch

from lego_min.sim.panda import panda_tcp_position
from lego_min.policy.oracle import raw_pose_matrix, object_state_vector, object_vertices_and_com
from lego_min.sim.grasps import footprint_axes
from lego_min.sim.recording import read_json, read_trajectory


REST_CLOSING_YAW = float(np.pi / 2)  # the closing axis at the rest pose, world -y, modulo pi


def yaw_mod_pi(vector) -> float:
    """Horizontal direction of a (closing) axis as an angle in [0, pi): the jaw is symmetric."""
    return float(np.arctan2(vector[1], vector[0]) % np.pi)


def angle_between_mod_pi(a, b) -> np.ndarray:
    """|a - b| for angles defined modulo pi, in [0, pi/2]."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % np.pi
    return np.minimum(d, np.pi - d)


def demo_rows(dataset_dir: Path) -> list[dict]:
    """One row per successful demo: the object's state at rest and the grasp the demo executed."""
    rows = []
    for record in read_json(dataset_dir / "trajectories.json")["episodes"]:
        grasp = record.get("info", {}).get("grasp")
        if not record.get("success") or grasp is None:
            continue
        obj = record["env_kwargs"]["obj"]
        vertices, com_local = object_vertices_and_com(json.dumps(obj, sort_keys=True))
        trajectory = read_trajectory(dataset_dir, int(record["episode_id"]))
        pose = raw_pose_matrix(np.asarray(trajectory["env_states"]["actors"]["target"])[0, :7])
        state = object_state_vector(pose, vertices, com_local)
        short_axis, anisotropy = footprint_axes(vertices @ pose[:3, :3].T + pose[:3, 3])
        center_world = pose[:3, :3] @ np.asarray(grasp["center_object"]) + pose[:3, 3]
        actions = np.asarray(trajectory["actions"])
        closing_step = int(np.argmax(actions[:, 7] < 0))  # the first closing command: the arm is at the grasp
        rows.append({
            "episode_id": int(record["episode_id"]), "toy_id": record["toy_id"], "state": state,
            "grasp_offset_cm": float(np.linalg.norm(center_world[:2] - state[:2]) * 100),
            "closing_yaw": yaw_mod_pi(grasp["closing"]), "short_axis_yaw": yaw_mod_pi(short_axis),
            "anisotropy": float(anisotropy),
            "grasp_joints": actions[closing_step, :7].astype(np.float32),
            "tilt_deg": float(np.degrees(np.arccos(np.clip(-grasp["approach"][2], -1.0, 1.0)))),
        })
    return rows


def summarise(rows: list[dict]) -> dict:
    off_axis = np.degrees(angle_between_mod_pi([r["closing_yaw"] for r in rows], [r["short_axis_yaw"] for r in rows]))
    off_rest = np.degrees(angle_between_mod_pi([r["closing_yaw"] for r in rows], REST_CLOSING_YAW))
    elongated = np.array([r["anisotropy"] > 0.3 for r in rows])
    return {
        "n": len(rows),
        "grasp_offset_cm_median": round(float(np.median([r["grasp_offset_cm"] for r in rows])), 2),
        "closing_vs_short_axis_deg_median": round(float(np.median(off_axis)), 1),
        "closing_vs_short_axis_deg_median_elongated": round(float(np.median(off_axis[elongated])), 1) if elongated.any() else None,
        "closing_vs_short_axis_deg_median_roundish": round(float(np.median(off_axis[~elongated])), 1) if (~elongated).any() else None,
        "closing_vs_rest_axis_deg_median_roundish": round(float(np.median(off_rest[~elongated])), 1) if (~elongated).any() else None,
        "n_elongated": int(elongated.sum()),
        "share_within_15deg_of_short_axis": round(float(np.mean(off_axis < 15)), 3),
    }


def nearest_neighbour_yaw_error(train: list[dict], val: list[dict], k: int = 5) -> dict:
    """Predict each validation demo's closing yaw from its k nearest training demos (state space, metres)."""
    features = lambda rows: np.stack([np.concatenate([r["state"][:6], 0.05 * r["state"][6:]]) for r in rows])  # noqa: E731
    train_x, val_x = features(train), features(val)
    train_yaw = np.array([r["closing_yaw"] for r in train])
    errors = []
    for x, row in zip(val_x, val):
        nearest = np.argsort(np.linalg.norm(train_x - x, axis=1))[:k]
        doubled = 2 * train_yaw[nearest]  # average axes (mod pi) on the doubled-angle circle
        predicted = (np.arctan2(np.sin(doubled).mean(), np.cos(doubled).mean()) / 2) % np.pi
        errors.append(float(angle_between_mod_pi(predicted, row["closing_yaw"])))
    errors = np.degrees(errors)
    chance = np.degrees(np.pi / 4)  # the median error of a uniformly random axis
    return {"k": k, "median_error_deg": round(float(np.median(errors)), 1), "share_within_15deg": round(float(np.mean(errors < 15)), 3),
            "uniform_guess_median_deg": round(float(chance), 1)}


def fit_mlp(x: np.ndarray, y: np.ndarray, steps: int = 3000, seed: int = 0):
    """A 2-layer MLP (256 wide, L1 loss, AdamW) on standardised inputs and targets; returns predict(x)."""
    torch.manual_seed(seed)
    x_mean, x_std, y_mean, y_std = x.mean(0), x.std(0) + 1e-6, y.mean(0), y.std(0) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.GELU(), torch.nn.Linear(256, 256), torch.nn.GELU(),
                              torch.nn.Linear(256, y.shape[1]))
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    inputs, targets = torch.tensor((x - x_mean) / x_std), torch.tensor((y - y_mean) / y_std)
    for _ in range(steps):
        batch = torch.randint(0, len(inputs), (64,))
        loss = (net(inputs[batch]) - targets[batch]).abs().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return lambda q: net(torch.tensor((q - x_mean) / x_std)).detach().numpy() * y_std + y_mean


def grasp_joint_regression(train: list[dict], val: list[dict]) -> dict:
    """TCP error (cm) of the grasp's joint targets predicted from the object's state by an MLP (train -> val)."""
    state = lambda rows: np.stack([r["state"] for r in rows]).astype(np.float32)  # noqa: E731
    joints = lambda rows: np.stack([r["grasp_joints"] for r in rows])  # noqa: E731
    tcp = lambda q: np.stack([panda_tcp_position(row) for row in q])  # noqa: E731

    def median_cm(predicted: np.ndarray, demonstrated: np.ndarray, dims: slice = slice(None)) -> float:
        return round(float(np.median(np.linalg.norm(predicted[:, dims] - demonstrated[:, dims], axis=1)) * 100), 2)

    predict = fit_mlp(state(train), joints(train))
    # the same MLP asked for the grasp's TCP position instead of joint angles, and the rule "the centre of mass
    # plus the training demos' mean offset": how much of the error the joint space itself adds
    val_tcp, train_tcp = tcp(joints(val)), tcp(joints(train))
    predict_tcp = fit_mlp(state(train), train_tcp.astype(np.float32))
    mean_offset = (train_tcp - state(train)[:, :3]).mean(0)
    predicted_val_tcp = tcp(predict(state(val)))
    top_down = np.array([r["tilt_deg"] < 10 for r in val])
    horizontal = slice(0, 2)
    out = {
        "tilt_deg_median_train": round(float(np.median([r["tilt_deg"] for r in train])), 1),
        "share_tilted_over_10deg_train": round(float(np.mean([r["tilt_deg"] > 10 for r in train])), 3),
        "mlp_tcp_error_cm_val": median_cm(predicted_val_tcp, val_tcp),
        "mlp_tcp_error_cm_train": median_cm(tcp(predict(state(train))), train_tcp),
        "mean_joints_tcp_error_cm_val": median_cm(tcp(joints(train).mean(0, keepdims=True)), val_tcp),
        "horizontal_cm_val": {"mlp_joints": median_cm(predicted_val_tcp, val_tcp, horizontal),
                              "mlp_tcp_position": median_cm(predict_tcp(state(val)), val_tcp, horizontal),
                              "center_of_mass_plus_mean_offset": median_cm(state(val)[:, :3] + mean_offset, val_tcp, horizontal)},
        "n_top_down_val": int(top_down.sum()),
    }
    if top_down.any():
        out["mlp_tcp_error_cm_top_down_val"] = median_cm(predicted_val_tcp[top_down], val_tcp[top_down])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--demos", type=Path, required=True, help="the training demo folder")
    parser.add_argument("--val", type=Path, required=True, help="the validation toys' demo folder")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    t0 = time.perf_counter()
    train, val = demo_rows(args.demos), demo_rows(args.val)
    result = {
        "command": "python benchmarks/grasp_predictability.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items()),
        "train": summarise(train), "val": summarise(val),
        "nearest_neighbour_closing_yaw_val": nearest_neighbour_yaw_error(train, val),
        "grasp_joint_regression": grasp_joint_regression(train, val),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
