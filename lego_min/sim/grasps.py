"""Antipodal grasp candidates for the Panda's parallel gripper, and their ranking.

Works on any triangle mesh in the world frame (a composite toy, a YCB object): sample a surface point,
cast a ray through the object to the opposite wall, keep the pair when both contacts lie inside each
other's friction cone and the gap fits the gripper, then choose approach directions within a cone around
straight down. Ranking prefers firm (antipodal), central (near the centre of mass), vertical grasps
that leave the fingertips clear of the table.

Frames follow ManiSkill's `Panda.build_grasp_pose`: the TCP frame's columns are (ortho, closing, approach),
so z is the direction the hand moves in and y the direction the fingers close along.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from lego_min.sim.panda import PANDA_MAX_OPENING

# panda_hand_tcp sits about 1 cm above the fingertips' lower edge and the pads reach ~4.5 cm above it.
FINGERTIP_BELOW_TCP = 0.011
FINGER_PAD_LENGTH = 0.045
CONTACT_ABOVE_TIP = 0.004
MAX_CONTACT_DEPTH = 0.02  # contacts at most this far up the pads from the TCP (mid-pad is firm)
PAD_HALF_WIDTH = 0.012  # finger width along the TCP's x axis
FINGER_THICKNESS = 0.022  # a finger's extent outward from its pad along the closing axis
PALM_HALF_SIZE = (0.035, 0.11)  # panda_hand footprint in the TCP's x, y  # a contact must lie this far above the fingertips' lower edge to be pinched


@dataclass
class GraspConfig:
    """How grasp candidates are sampled and scored."""

    n_surface_samples: int = 384  # surface points tried as the first contact
    friction: float = 0.6  # Coulomb coefficient assumed for the contact test (cone half-angle atan(mu))
    max_width: float = 0.072  # widest object gap accepted (under the 8 cm opening, leaves clearance)
    min_width: float = 0.004
    approach_cone_deg: float = 40.0  # largest angle between the approach axis and straight down
    # The jaw is symmetric: closing along c or -c is the same grasp with the wrist turned by pi. Keeping the
    # sign with closing . reference >= 0, where reference is the closing axis at the rest pose (world -y),
    # turns the wrist at most pi/2 from home and gives every grasp one wrist angle to imitate. None: keep the
    # sign the sampled contact order happens to give (both wrist angles appear in the demos).
    closing_reference: tuple[float, float, float] | None = (0.0, -1.0, 0.0)
    n_approach_samples: int = 3  # approach directions tried per contact pair
    table_clearance: float = 0.003  # fingertips stay this far above the table
    # Score weights (higher score = better grasp). Each term is scaled to roughly [0, 1].
    w_antipodal: float = 1.0
    w_center: float = 1.5
    w_vertical: float = 0.7
    w_height: float = 0.3
    center_scale: float = 0.05  # metres at which the centre-of-mass term has fallen to exp(-1)


@dataclass
class Grasp:
    """One grasp: a TCP pose (centre + axes) and the contact pair that motivated it."""

    center: np.ndarray  # (3,) TCP position in the world frame
    closing: np.ndarray  # (3,) unit, direction the fingers close along (contact 1 -> contact 2)
    approach: np.ndarray  # (3,) unit, direction the hand travels to reach the object (mostly -z)
    width: float  # gap between the two contacts, metres
    contacts: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    score: float = 0.0
    terms: dict = field(default_factory=dict)

    def matrix(self) -> np.ndarray:
        """4x4 TCP pose, columns (ortho, closing, approach) like ManiSkill's build_grasp_pose."""
        ortho = np.cross(self.closing, self.approach)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([ortho, self.closing, self.approach], axis=1)
        pose[:3, 3] = self.center
        return pose


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def _moller_trumbore(origins, directions, v0, v1, v2, max_distance) -> np.ndarray:
    """Distances along the rays to the triangles (v0, v1, v2), inf where a ray misses; any broadcastable shapes
    (..., 3): all rays x all triangles, or one (ray, triangle) pair per row."""
    edge1, edge2 = v1 - v0, v2 - v0
    pvec = np.cross(directions, edge2)
    det = np.sum(edge1 * pvec, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_det = 1.0 / det
        tvec = origins - v0
        u = np.sum(tvec * pvec, axis=-1) * inv_det
        qvec = np.cross(tvec, edge1)
        v = np.sum(directions * qvec, axis=-1) * inv_det
        t = np.sum(edge2 * qvec, axis=-1) * inv_det
        valid = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < max_distance)
    return np.where(valid, t, np.inf)


def ray_mesh_hits(origins, directions, triangles, max_distance=np.inf):
    """Möller-Trumbore for many rays against all triangles (numpy, no rtree needed).

    Returns (t (R, F) distances with inf where a ray misses a triangle). Small meshes only: R x F floats.
    """
    origins = np.asarray(origins, float)[:, None, :]
    directions = np.asarray(directions, float)[:, None, :]
    v0, v1, v2 = (triangles[None, :, i, :] for i in range(3))
    return _moller_trumbore(origins, directions, v0, v1, v2, max_distance)


DENSE_PAIRS = 200_000  # rays x triangles below which every pair is tested: culling would cost more than it saves


def first_hits(origins, directions, mesh: trimesh.Trimesh, max_distance=np.inf):
    """First hit of each ray: (distance (R,), face index (R,), -1 where it misses).

    Rays of a finite length can only hit a triangle whose bounding box meets their own, so on a large mesh (the
    depth-grasp baseline's extruded surface: ~10,000 triangles) only those pairs are tested: the same hits, the
    same face on a tie (the lowest index, as argmin's), at a fraction of the cost."""
    origins, directions = np.asarray(origins, float), np.asarray(directions, float)
    triangles = mesh.triangles
    if not np.isfinite(max_distance) or len(origins) * len(triangles) < DENSE_PAIRS:
        t = ray_mesh_hits(origins, directions, triangles, max_distance)
        face = np.argmin(t, axis=1)
        dist = t[np.arange(len(t)), face]
        return dist, np.where(np.isfinite(dist), face, -1)
    ends = origins + max_distance * directions
    low, high = np.minimum(origins, ends), np.maximum(origins, ends)
    margin = 1e-9  # a triangle in the plane of an axis-aligned ray still counts as met
    box_low, box_high = triangles.min(axis=1) - margin, triangles.max(axis=1) + margin  # (F, 3)
    near = np.ones((len(origins), len(triangles)), bool)
    for axis in range(3):  # one axis at a time keeps the temporary (R, F) arrays boolean
        near &= (low[:, None, axis] <= box_high[None, :, axis]) & (high[:, None, axis] >= box_low[None, :, axis])
    ray, face = np.nonzero(near)
    tri = triangles[face]
    t = _moller_trumbore(origins[ray], directions[ray], tri[:, 0], tri[:, 1], tri[:, 2], max_distance)
    hit = np.isfinite(t)
    ray, face, t = ray[hit], face[hit], t[hit]
    order = np.lexsort((face, t, ray))  # by ray, then distance, then face index
    ray, face, t = ray[order], face[order], t[order]
    first = np.concatenate([[True], ray[1:] != ray[:-1]]) if len(ray) else np.zeros(0, bool)
    dist, faces = np.full(len(origins), np.inf), np.full(len(origins), -1)
    dist[ray[first]], faces[ray[first]] = t[first], face[first]
    return dist, faces


def outer_surface(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """One watertight outer surface: overlapping parts of a composite are unioned (manifold3d)."""
    bodies = mesh.split(only_watertight=False)
    if len(bodies) <= 1:
        return mesh
    try:
        union = trimesh.boolean.union(bodies, engine="manifold")
        if union is not None and len(union.faces):
            return union
    except Exception:  # a non-watertight part: fall back to the raw surface, the ray tests stay valid
        pass
    return mesh


def is_antipodal(p1, n1, p2, n2, friction: float) -> bool:
    """Do two contacts with outward normals n1, n2 form a force-closure pair under Coulomb friction?

    The line p1 -> p2 must lie inside the friction cone of both contacts: a finger at p1 pushes along -n1
    (into the object) and may deviate from it by at most atan(friction).
    """
    line = np.asarray(p2, float) - np.asarray(p1, float)
    length = np.linalg.norm(line)
    if length < 1e-9:
        return False
    line = line / length
    cos_limit = np.cos(np.arctan(friction))
    # finger 1 pushes from p1 towards p2 (along the line), finger 2 from p2 towards p1 (against it)
    return bool(np.dot(-np.asarray(n1), line) >= cos_limit and np.dot(-np.asarray(n2), -line) >= cos_limit)


def antipodal_alignment(p1, n1, p2, n2) -> float:
    """The worse of the two contacts' cosines between the pushing direction and the inward normal."""
    line = (p2 - p1) / max(np.linalg.norm(p2 - p1), 1e-9)
    return float(min(np.dot(-n1, line), np.dot(n2, line)))


def approach_directions(closing, cone_deg: float, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Up to n approach axes perpendicular to `closing` and within cone_deg of straight down."""
    down = np.array([0.0, 0.0, -1.0])
    base = down - np.dot(down, closing) * closing  # the most vertical direction perpendicular to closing
    if np.linalg.norm(base) < 1e-6:
        return []
    base /= np.linalg.norm(base)
    tilt_of_base = np.degrees(np.arccos(np.clip(np.dot(base, down), -1, 1)))
    if tilt_of_base > cone_deg:
        return []
    side = np.cross(closing, base)
    out = [base]
    for _ in range(n - 1):  # rotate about the closing axis by a random angle, keep those inside the cone
        angle = np.radians(rng.uniform(-cone_deg, cone_deg))
        direction = np.cos(angle) * base + np.sin(angle) * side
        if np.degrees(np.arccos(np.clip(np.dot(direction, down), -1, 1))) <= cone_deg:
            out.append(direction)
    return out


def outside_jaw(points: np.ndarray, grasp_pose: np.ndarray, inner_half_gap: float = PANDA_MAX_OPENING / 2 - 0.003) -> np.ndarray:
    """The points a descending open gripper would hit: all but those between the two finger pads.

    In the TCP frame the fingers close along y and the pads reach from the tips (z = +1 cm) back to the
    palm (z = -4.5 cm). Points between the pads (|y| < inner_half_gap) are the object being grasped.
    """
    local = (points - grasp_pose[:3, 3]) @ grasp_pose[:3, :3]
    between = (np.abs(local[:, 1]) < inner_half_gap) & (local[:, 2] > -FINGER_PAD_LENGTH)
    return points[~between]


def offset_pose(pose: np.ndarray, distance: float) -> np.ndarray:
    """Move a TCP pose back along its own approach axis (z) by `distance` metres (pre-grasp, retreat)."""
    out = pose.copy()
    out[:3, 3] = pose[:3, 3] - distance * pose[:3, 2]
    return out


# --------------------------------------------------------------------------------------------------
# Sampling and ranking
# --------------------------------------------------------------------------------------------------


def score_grasp(grasp: Grasp, center_of_mass, table_z: float, config: GraspConfig) -> float:
    """Weighted sum of four terms, each roughly in [0, 1]; fills grasp.terms and grasp.score."""
    cos_limit = np.cos(np.arctan(config.friction))
    alignment = antipodal_alignment(grasp.contacts[0], grasp.terms["n1"], grasp.contacts[1], grasp.terms["n2"])
    antipodal = (alignment - cos_limit) / (1 - cos_limit)
    # distance from the centre of mass to the closing line: torque the fingers must resist while lifting
    offset = np.asarray(center_of_mass) - grasp.center
    offset_perp = offset - np.dot(offset, grasp.closing) * grasp.closing
    center = np.exp(-np.linalg.norm(offset_perp) / config.center_scale)
    vertical = float(np.dot(grasp.approach, [0, 0, -1]))
    height = np.clip((grasp.center[2] - table_z) / 0.03, 0, 1)
    grasp.terms.update(antipodal=antipodal, center=center, vertical=vertical, height=height)
    grasp.score = float(
        config.w_antipodal * antipodal + config.w_center * center + config.w_vertical * vertical + config.w_height * height
    )
    return grasp.score


def _tcp_frame(center, closing, approach) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = np.stack([np.cross(closing, approach), closing, approach], axis=1)
    pose[:3, 3] = center
    return pose


def grasp_depth(frame: np.ndarray, cloud: np.ndarray, table_z: float, config: GraspConfig) -> float | None:
    """How far past the contacts' midpoint to push the TCP along the approach axis, or None if no depth works.

    Deeper puts the contacts mid-pad (firmer); it is capped by the palm (object material above the pads
    must stay clear of the hand) and by the table (fingertips above it). Shallower than the fingertips'
    reach misses the contacts. A finger landing on material outside the jaw rejects the candidate.
    """
    local = (cloud - frame[:3, 3]) @ frame[:3, :3]
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    inner = PANDA_MAX_OPENING / 2 - 0.002
    finger_column = (np.abs(x) < PAD_HALF_WIDTH) & (np.abs(y) > inner) & (np.abs(y) < inner + FINGER_THICKNESS)
    if np.any(finger_column & (z > -FINGER_PAD_LENGTH) & (z < FINGERTIP_BELOW_TCP)):
        return None
    upper = [MAX_CONTACT_DEPTH]
    palm = (np.abs(x) < PALM_HALF_SIZE[0]) & (np.abs(y) < PALM_HALF_SIZE[1])
    if np.any(palm):  # material under the palm: the palm (at z = -pad length) must stay 5 mm above it
        upper.append(float(z[palm].min()) + FINGER_PAD_LENGTH - 0.005)
    approach_down = -frame[2, 2]
    if approach_down > 1e-3:  # the fingertips, FINGERTIP_BELOW_TCP past the TCP, stay above the table
        tip_height = frame[2, 3] - FINGERTIP_BELOW_TCP * approach_down - (table_z + config.table_clearance)
        upper.append(tip_height / approach_down)
    depth = min(upper)
    return depth if depth >= -(FINGERTIP_BELOW_TCP - CONTACT_ABOVE_TIP) else None


def sample_grasps(
    mesh: trimesh.Trimesh,
    center_of_mass,
    table_z: float = 0.0,
    config: GraspConfig = GraspConfig(),
    rng: np.random.Generator | None = None,
) -> list[Grasp]:
    """Antipodal grasp candidates on a world-frame mesh, best score first."""
    rng = np.random.default_rng() if rng is None else rng
    surface = outer_surface(mesh)
    points, face_index = trimesh.sample.sample_surface(surface, config.n_surface_samples, seed=int(rng.integers(2**31)))
    normals = surface.face_normals[face_index]
    # 1) the opposite wall: cast from each point into the object along its inward normal
    width, hit_face = first_hits(points - 1e-5 * normals, -normals, surface, config.max_width + 0.01)
    keep = (hit_face >= 0) & (width >= config.min_width) & (width <= config.max_width)
    cloud = np.concatenate([points, surface.vertices])  # what the hand must not land on
    grasps: list[Grasp] = []
    half_open = PANDA_MAX_OPENING / 2
    for i in np.flatnonzero(keep):
        p1, n1 = points[i], normals[i]
        p2 = p1 - width[i] * n1
        closing = (p2 - p1) / np.linalg.norm(p2 - p1)
        mid = 0.5 * (p1 + p2)
        # 2) what the fingers really touch: the outermost surface within the open jaw on each side
        origins = np.stack([mid - half_open * closing, mid + half_open * closing])
        dist, faces = first_hits(origins, np.stack([closing, -closing]), surface, half_open)
        if np.any(faces < 0):
            continue
        c1, c2 = origins[0] + dist[0] * closing, origins[1] - dist[1] * closing
        m1, m2 = surface.face_normals[faces[0]], surface.face_normals[faces[1]]
        if np.dot(m1, closing) > 0 or np.dot(m2, closing) < 0:  # a finger would start inside material
            continue
        if config.closing_reference is not None and np.dot(closing, config.closing_reference) < 0:
            closing, c1, c2, m1, m2 = -closing, c2, c1, m2, m1  # the same grasp, the wrist turned less
        real_width = np.linalg.norm(c2 - c1)
        if real_width > config.max_width or not is_antipodal(c1, m1, c2, m2, config.friction):
            continue
        for approach in approach_directions(closing, config.approach_cone_deg, config.n_approach_samples, rng):
            frame = _tcp_frame(0.5 * (c1 + c2), closing, approach)
            depth = grasp_depth(frame, cloud, table_z, config)
            if depth is None:
                continue
            center = frame[:3, 3] + depth * approach
            grasp = Grasp(center=center, closing=closing, approach=approach, width=float(real_width),
                          contacts=np.stack([c1, c2]), terms=dict(n1=m1, n2=m2))
            score_grasp(grasp, center_of_mass, table_z, config)
            grasps.append(grasp)
    grasps.sort(key=lambda g: -g.score)
    return grasps


def footprint_axes(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The horizontal short axis (unit, 3-D) of a point set's footprint, and how elongated it is (0 round .. 1 a line)."""
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    eigenvalues, eigenvectors = np.linalg.eigh(xy.T @ xy)  # ascending: column 0 is the short axis
    anisotropy = 1.0 - np.sqrt(max(eigenvalues[0], 0.0) / max(eigenvalues[1], 1e-12))
    return np.append(eigenvectors[:, 0], 0.0), float(anisotropy)


def canonical_order(grasps: list[Grasp], object_points: np.ndarray, config: GraspConfig = GraspConfig(),
                    weight: float = 1.0) -> list[Grasp]:
    """Rank candidates by score plus a bonus for closing along the axis a policy can predict from the object's look.

    Among equally good grasps the sampler's pick is arbitrary: a sphere or a square block can be closed along
    any of several horizontal directions, and the demos then turn the wrist at random between them (measured by
    benchmarks/grasp_predictability.py on the best-grasp course demos: for round footprints the closing axis lies
    a median 48 degrees from the rest pose's, 45 being random). The preferred axis is the footprint's short axis for an
    elongated object and the rest pose's closing axis (no wrist turn) for a round one, blended by elongation,
    so one object state has one closing direction to imitate.
    """
    short_axis, anisotropy = footprint_axes(object_points)
    reference = np.asarray(config.closing_reference or GraspConfig.closing_reference, float)  # None: the default axis
    for grasp in grasps:
        horizontal = grasp.closing * np.array([1.0, 1.0, 0.0])
        horizontal /= max(np.linalg.norm(horizontal), 1e-9)
        yaw = anisotropy * np.dot(horizontal, short_axis) ** 2 + (1 - anisotropy) * np.dot(horizontal, reference) ** 2
        grasp.terms["canonical_yaw"] = float(yaw)
    return sorted(grasps, key=lambda g: -(g.score + weight * g.terms["canonical_yaw"]))


TOLERANCE_STEPS = (0.005, 0.01, 0.015, 0.02, 0.025, 0.03)  # m: the shifts lateral_tolerance tries


def lateral_tolerance(grasp: Grasp, surface: trimesh.Trimesh, cloud: np.ndarray, config: GraspConfig = GraspConfig(),
                      steps: tuple[float, ...] = TOLERANCE_STEPS) -> float:
    """How far (m) the hand may land beside this grasp and still close on the object: the largest of `steps` such
    that, shifted by it or any smaller step in each of the jaw's four sideways directions (along the closing axis
    and across the pads, both ways), the hand lands no finger on material and its closing fingers meet an antipodal
    pair within the jaw. 0.0 when the first step already fails.

    The shifted grasp must pass the sampler's own geometric tests (sample_grasps, grasp_depth), so the measure is
    conservative: replanned and executed, demos still lift most of the time 5 mm off and often 1 cm off
    (benchmarks/grasp_tolerance.py). A cloned policy lands its hand 2-3 cm beside a demo's grasp (chapter 5's
    ladder; benchmarks/grasp_clearance.py compares the two). `surface` is the object's outer surface (world
    frame), `cloud` points on it (what a finger must not land on).
    """
    pose = grasp.matrix()
    # the sampler's own tests (sample_grasps, grasp_depth) run in the frame at the contacts' midpoint, before the
    # TCP is pushed deeper along the approach: shift that frame
    pose[:3, 3] = grasp.contacts.mean(axis=0) if np.any(grasp.contacts) else grasp.center
    closing = pose[:3, 1]
    inner = PANDA_MAX_OPENING / 2 - 0.002
    directions = [pose[:3, 0], -pose[:3, 0], closing, -closing]
    centres = np.array([[pose[:3, 3] + d * u for d in steps] for u in directions]).reshape(-1, 3)  # (4 * S, 3)
    # each finger closes from the open jaw until it meets material anywhere across the jaw: the first finger to
    # touch pushes the part until the other meets it, so a part off the jaw's centre is still held
    origins = np.concatenate([centres - inner * closing, centres + inner * closing])
    rays = np.concatenate([np.tile(closing, (len(centres), 1)), np.tile(-closing, (len(centres), 1))])
    dist, faces = first_hits(origins, rays, surface, 2 * inner)
    ok = np.ones(len(centres), bool)
    for k, centre in enumerate(centres):
        a, b = k, k + len(centres)
        if faces[a] < 0 or faces[b] < 0:
            ok[k] = False
            continue
        c1, c2 = origins[a] + dist[a] * closing, origins[b] - dist[b] * closing
        m1, m2 = surface.face_normals[faces[a]], surface.face_normals[faces[b]]
        local = (cloud - centre) @ pose[:3, :3]
        on_finger = ((np.abs(local[:, 0]) < PAD_HALF_WIDTH) & (np.abs(local[:, 1]) > inner)
                     & (np.abs(local[:, 1]) < inner + FINGER_THICKNESS)
                     & (local[:, 2] > -FINGER_PAD_LENGTH) & (local[:, 2] < FINGERTIP_BELOW_TCP))
        ok[k] = (np.linalg.norm(c2 - c1) <= config.max_width and is_antipodal(c1, m1, c2, m2, config.friction)
                 and not on_finger.any())
    in_a_row = ok.reshape(len(directions), len(steps)).cumprod(axis=1).sum(axis=1)  # steps passed before the first failure
    n = int(in_a_row.min())
    return float(steps[n - 1]) if n else 0.0


def tolerant_order(grasps: list[Grasp], mesh: trimesh.Trimesh, config: GraspConfig = GraspConfig(),
                   top_k: int = 48, seed: int = 0) -> list[Grasp]:
    """The top_k candidates by score re-ranked by lateral_tolerance (the most forgiving first, ties by score),
    then the rest: demos whose grasp survives more of the offset a cloned policy closes with (issue 20, §3).
    Fills grasp.terms["tolerance"] (m) for the re-ranked ones."""
    surface = outer_surface(mesh)
    points, _ = trimesh.sample.sample_surface(surface, config.n_surface_samples, seed=seed)
    cloud = np.concatenate([points, surface.vertices])
    head = grasps[:top_k]
    for grasp in head:
        grasp.terms["tolerance"] = lateral_tolerance(grasp, surface, cloud, config)
    return sorted(head, key=lambda g: (-g.terms["tolerance"], -g.score)) + grasps[top_k:]


def diverse_order(grasps: list[Grasp], used_local: list[np.ndarray], world_from_object: np.ndarray,
                  rng: np.random.Generator, top_k: int = 12, min_distance: float = 0.015) -> list[Grasp]:
    """Order candidates so a new demo prefers a grasp unlike the ones earlier demos of this object used.

    `used_local` holds earlier grasp centres in the object frame. Candidates farther than min_distance from
    all of them come first, drawn at random among the top_k by score (so demos differ), then the rest.
    """
    object_from_world = np.linalg.inv(world_from_object)
    fresh, stale = [], []
    for grasp in grasps:
        local = object_from_world[:3, :3] @ grasp.center + object_from_world[:3, 3]
        near = any(np.linalg.norm(local - u) < min_distance for u in used_local)
        (stale if near else fresh).append(grasp)
    head = fresh[:top_k]
    weights = np.exp(np.array([g.score for g in head]) - max((g.score for g in head), default=0.0))
    order = list(rng.choice(len(head), size=len(head), replace=False, p=weights / weights.sum())) if head else []
    return [head[i] for i in order] + fresh[top_k:] + stale
