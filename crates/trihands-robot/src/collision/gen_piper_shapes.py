#!/usr/bin/env python3
"""Generates piper_shapes.json: one convex primitive per Piper link — a capsule or an axis-aligned box,
whichever has the smaller volume — that encloses every vertex of the link's upstream collision mesh
(URDF B's <collision> STL files), in the link's own frame.

The meshes are not in this repository (9 MB); they are read from a git checkout of
agilexrobotics/Piper_ros_moveit (MIT), branch ros-humble-moveit, `src/piper_description/meshes/`:

    git clone -b ros-humble-moveit https://github.com/agilexrobotics/Piper_ros_moveit
    python3 gen_piper_shapes.py Piper_ros_moveit > piper_shapes.json

Fit (pure Python, no numpy): for each candidate axis (the three principal axes of the vertices, by
power iteration on their covariance, and the link frame's x, y, z) through the vertices' mean, the radius is the largest distance of a vertex from that axis; the segment ends
are then the tightest ones for which every vertex is within the radius of the segment. Every vertex
is inside the capsule by construction (checked again before writing). The candidate with the smallest
volume is kept, unless the vertices' axis-aligned box in the frame (rounded outwards to 1 µm) is
smaller still.

The fingers (link7, link8) are prismatic: each finger's shape is fitted, in the link6 frame, to the
finger's vertices at both ends of its travel (closed and fully open), so it encloses the finger at every
opening (both shapes are convex; the finger moves along a straight line).
"""
import hashlib, json, math, struct, subprocess, sys

MESHES = "src/piper_description/meshes"
BRANCH = "ros-humble-moveit"
# URDF B (fixtures/robot/urdf/piper_ros_moveit_humble/piper_description.urdf) finger joints, in the
# gripper_base frame (= link6, fixed identity joint): origin xyz, rpy, axis, travel (m).
FINGERS = {
    "link7": ((0.0, 0.0, 0.1358), (1.5708, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.035)),
    "link8": ((0.0, 0.0, 0.1358), (1.5708, 0.0, -3.1416), (0.0, 0.0, -1.0), (-0.035, 0.0)),
}
ARM = ["base_link", "link1", "link2", "link3", "link4", "link5", "link6", "gripper_base"]


def git_blob(repo, path):
    rev = f"{BRANCH}:{path}"
    sha = subprocess.check_output(["git", "-C", repo, "rev-parse", rev], text=True).strip()
    data = subprocess.check_output(["git", "-C", repo, "cat-file", "blob", sha])
    return sha, data


def stl_vertices(data):
    """Unique vertices of a binary STL."""
    (count,) = struct.unpack_from("<I", data, 80)
    if len(data) != 84 + 50 * count:
        raise ValueError(f"not a binary STL ({len(data)} bytes for {count} triangles)")
    seen = set()
    for i in range(count):
        base = 84 + 50 * i + 12
        for k in range(3):
            seen.add(struct.unpack_from("<3f", data, base + 12 * k))
    return [tuple(float(c) for c in v) for v in seen]


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


def apply(m, t, v):
    return tuple(sum(m[i][j] * v[j] for j in range(3)) + t[i] for i in range(3))


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def capsule_along(points, c, axis):
    proj = []
    for p in points:
        d = [p[i] - c[i] for i in range(3)]
        s = dot(d, axis)
        proj.append((s, max(dot(d, d) - s * s, 0.0)))
    r = math.sqrt(max(rho2 for _, rho2 in proj)) * (1.0 + 1e-9) + 1e-9
    lo = min(s + math.sqrt(max(r * r - rho2, 0.0)) for s, rho2 in proj)
    hi = max(s - math.sqrt(max(r * r - rho2, 0.0)) for s, rho2 in proj)
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    a = [c[i] + lo * axis[i] for i in range(3)]
    b = [c[i] + hi * axis[i] for i in range(3)]
    return a, b, r


def principal_axes(points, c):
    n = len(points)
    cov = [[sum((p[i] - c[i]) * (p[j] - c[j]) for p in points) / n for j in range(3)] for i in range(3)]
    axes = []
    for _ in range(3):
        axis = [1.0, 0.7, 0.3]
        for _ in range(300):
            w = [dot(cov[i], axis) for i in range(3)]
            for e in axes:  # deflate: stay orthogonal to the axes found
                k = dot(w, e)
                w = [w[i] - k * e[i] for i in range(3)]
            norm = math.sqrt(dot(w, w))
            if norm < 1e-15:
                break
            axis = [x / norm for x in w]
        axes.append(axis)
    return axes


def fit_capsule(points):
    """The smallest-volume capsule over candidate axes: the three principal axes and the frame axes."""
    c = [sum(p[i] for p in points) / len(points) for i in range(3)]
    candidates = principal_axes(points, c) + [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    best = None
    for axis in candidates:
        a, b, r = capsule_along(points, c, axis)
        volume = math.pi * r * r * math.dist(a, b) + 4.0 / 3.0 * math.pi * r**3
        if best is None or volume < best[0]:
            best = (volume, a, b, r)
    return best[1:]


def segment_distance(p, a, b):
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    l2 = dot(ab, ab)
    t = 0.0 if l2 == 0.0 else min(max(dot(ap, ab) / l2, 0.0), 1.0)
    q = [a[i] + t * ab[i] for i in range(3)]
    return math.dist(p, q)


def main():
    repo = sys.argv[1]
    head = subprocess.check_output(["git", "-C", repo, "rev-parse", BRANCH], text=True).strip()
    bodies = []
    for link in ARM + list(FINGERS):
        sha, data = git_blob(repo, f"{MESHES}/{link}.STL")
        verts = stl_vertices(data)
        # gripper_base hangs off link6 through a fixed identity joint (joint6_to_gripper_base).
        frame = "link6" if link == "gripper_base" else link
        points = verts
        if link in FINGERS:
            xyz, rpy, axis, travel = FINGERS[link]
            m = rpy_matrix(*rpy)
            points = []
            for stroke in travel:
                t = [xyz[i] + sum(m[i][j] * axis[j] for j in range(3)) * stroke for i in range(3)]
                points += [apply(m, t, v) for v in verts]
            frame = "link6"
        a, b, r = fit_capsule(points)
        a, b = [round(x, 6) for x in a], [round(x, 6) for x in b]
        # Rounded up so that the 1 µm rounding of the ends cannot uncover a vertex.
        r = math.ceil((r + 2e-6) * 1e6) / 1e6
        worst = max(segment_distance(p, a, b) for p in points)
        assert worst <= r, (link, worst, r)
        capsule_volume = math.pi * r * r * math.dist(a, b) + 4.0 / 3.0 * math.pi * r**3
        # The axis-aligned box of the vertices in the frame, rounded outwards to 1 µm.
        lo = [math.floor(min(p[i] for p in points) * 1e6) / 1e6 for i in range(3)]
        hi = [math.ceil(max(p[i] for p in points) * 1e6) / 1e6 for i in range(3)]
        box_volume = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
        if box_volume < capsule_volume:
            shape = {"cuboid": {"min_m": lo, "max_m": hi}}
        else:
            shape = {"capsule": {"a_m": a, "b_m": b, "radius_m": r}}
        bodies.append({
            "name": link,
            "frame": frame,
            "shape": shape,
            "volume_l": round(min(box_volume, capsule_volume) * 1e3, 4),
            "mesh": f"{MESHES}/{link}.STL",
            "mesh_blob": sha,
            "mesh_sha256": hashlib.sha256(data).hexdigest(),
            "vertices": len(verts),
        })
    out = {
        "source": "agilexrobotics/Piper_ros_moveit",
        "branch": BRANCH,
        "commit": head,
        "license": "MIT (Copyright (c) 2025 agilexrobotics); meshes not copied, only these fitted shapes",
        "generator": "crates/trihands-robot/src/collision/gen_piper_shapes.py",
        "bodies": bodies,
    }
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
