"""The similarity study (the paper's "Geometric Similarity Between Training Toys and Target Objects"): does a
ycb16 object succeed more often when it looks like a training toy?

For every ycb16 object, the Chamfer distance to its closest training toy: both collision meshes are sampled
on their surface, centred on their centroid, scaled to unit RMS radius (so a can and a toy cylinder of another
size still match) and turned into their principal axes (the best of the four proper sign flips is kept); the
distance is the mean nearest-neighbour distance, averaged both ways. The paper buckets its 65 objects into
easy / medium / hard at the 33rd and 66th percentiles and finds the success flat across them (75.6, 83.0,
81.5 %); here the same buckets over the 16 objects, and the rank correlation of distance and success.
"""

from __future__ import annotations

import numpy as np

N_POINTS = 1500
PAPER_BUCKETS = {"easy": 75.6, "medium": 83.0, "hard": 81.5}  # the paper's table, 65 ManiSkill objects
# the four proper (determinant +1) sign flips of a principal frame
FLIPS = [np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]


def normalised_points(mesh, n: int = N_POINTS, seed: int = 0) -> np.ndarray:
    """(n, 3) surface samples, centred, unit RMS radius, in the mesh's principal axes (largest variance first)."""
    import trimesh

    points, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    points = np.asarray(points, np.float64)
    points -= points.mean(axis=0)
    points /= np.sqrt((points**2).sum(axis=1).mean())
    _, _, axes = np.linalg.svd(points, full_matrices=False)
    if np.linalg.det(axes) < 0:  # keep a rotation, not a mirror
        axes[2] *= -1
    return points @ axes.T


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Mean nearest-neighbour distance from a to b and from b to a, averaged."""
    from scipy.spatial import cKDTree

    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def closest(target: np.ndarray, candidates: list[np.ndarray]) -> tuple[int, float]:
    """(index, distance) of the candidate closest to `target`, over the principal frame's sign flips."""
    best = (-1, np.inf)
    for i, points in enumerate(candidates):
        distance = min(chamfer(target @ flip, points) for flip in FLIPS)
        if distance < best[1]:
            best = (i, distance)
    return best


def similarity_table(object_meshes: dict, toy_meshes: dict, successes: dict) -> dict:
    """object_meshes / toy_meshes {id: trimesh}, successes {object id: (n_success, n_trials)} -> the study's
    result: each object's closest toy and distance, the three buckets, and the rank correlation."""
    from scipy.stats import spearmanr

    from lego_min.policy.stats import wilson_interval

    toy_ids = list(toy_meshes)
    toy_points = [normalised_points(toy_meshes[t]) for t in toy_ids]
    rows = []
    for object_id, mesh in object_meshes.items():
        index, distance = closest(normalised_points(mesh), toy_points)
        wins, trials = successes[object_id]
        rows.append({"object_id": object_id, "closest_toy": toy_ids[index], "chamfer": round(float(distance), 4),
                     "n_success": int(wins), "n_trials": int(trials), "pc_success": 100.0 * wins / trials})
    distances = np.array([r["chamfer"] for r in rows])
    low, high = np.percentile(distances, [100 / 3, 200 / 3])
    buckets = {}
    for name, keep in (("easy", distances <= low), ("medium", (distances > low) & (distances <= high)), ("hard", distances > high)):
        chosen = [r for r, k in zip(rows, keep) if k]
        if not chosen:  # too few objects for three buckets
            continue
        wins, trials = sum(r["n_success"] for r in chosen), sum(r["n_trials"] for r in chosen)
        ci = wilson_interval(wins, trials)
        cds = np.array([r["chamfer"] for r in chosen])
        buckets[name] = {"n_objects": len(chosen), "pc_success": 100.0 * wins / trials,
                         "ci_low": 100 * ci[0], "ci_high": 100 * ci[1], "cd_mean": float(cds.mean()), "cd_std": float(cds.std()),
                         "cd_min": float(cds.min()), "cd_max": float(cds.max()), "paper_pc_success": PAPER_BUCKETS[name]}
    rho, p = spearmanr(distances, [r["pc_success"] for r in rows])
    return {"objects": rows, "buckets": buckets, "spearman_rho": float(rho), "spearman_p": float(p)}


def plot(result: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["objects"]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.scatter([r["chamfer"] for r in rows], [r["pc_success"] for r in rows], color="tab:blue")
    for r in rows:
        ax.annotate(r["object_id"].split("_", 1)[1], (r["chamfer"], r["pc_success"]), fontsize=7, xytext=(3, 2),
                    textcoords="offset points")
    ax.set_xlabel("Chamfer distance to the closest training toy (normalised meshes)")
    ax.set_ylabel("success (%)")
    ax.set_title(f"similarity to the toys: Spearman rho = {result['spearman_rho']:.2f} (p = {result['spearman_p']:.2f})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(result: dict, source: str) -> str:
    lines = [f"Success per ycb16 object against its Chamfer distance to the closest training toy ({source}).", "",
             "| bucket | objects | success (95 % CI) | paper (65 objects) | CD mean | CD min-max |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, b in result["buckets"].items():
        lines.append(f"| {name} | {b['n_objects']} | {b['pc_success']:.1f} ({b['ci_low']:.0f}-{b['ci_high']:.0f}) | "
                     f"{b['paper_pc_success']:.1f} | {b['cd_mean']:.3f} | {b['cd_min']:.3f}-{b['cd_max']:.3f} |")
    lines += ["", f"Spearman rank correlation of distance and success: {result['spearman_rho']:.2f} "
              f"(p = {result['spearman_p']:.2f}, 16 objects).", "", "| object | closest toy | CD | success |",
              "|---|---|---:|---:|"]
    for r in sorted(result["objects"], key=lambda r: r["chamfer"]):
        lines.append(f"| {r['object_id']} | {r['closest_toy']} | {r['chamfer']:.3f} | {r['n_success']}/{r['n_trials']} |")
    return "\n".join(lines) + "\n"
