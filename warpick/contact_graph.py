"""The contact graph of settled piles, read from Newton's contact buffer: which part rests on which,
which touch, and how many contacts each part has (pile statistics, the near-only rule's supports)."""

from __future__ import annotations

import numpy as np


def contact_graph(contacts, body_q: np.ndarray, shape_body: np.ndarray, part_bodies: np.ndarray, *,
                  tolerance_m: float = 0.0005, min_normal_z: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(resting_on [W, N, N], contact_count [W, N], touching [W, N, N])`` from a collided contact buffer.

    Args:
        contacts: Newton's ``Contacts`` after ``collide`` (its rigid contacts are read).
        body_q: every body's pose [B, 7] (position [m], quaternion xyzw) in the collided state.
        shape_body: each collision shape's body (-1: static).
        part_bodies: body index of each world's parts [W, N].

    See :meth:`warpick.scene.Scene.contact_graph` for what each array means.
    """
    c = contacts
    count = int(c.rigid_contact_count.numpy()[0])
    worlds, n = part_bodies.shape
    out = np.zeros((worlds, n, n), dtype=bool)
    counts = np.zeros((worlds, n), dtype=np.int64)
    if count == 0:
        return out, counts, out.copy()
    s0, s1 = c.rigid_contact_shape0.numpy()[:count], c.rigid_contact_shape1.numpy()[:count]
    b0, b1 = shape_body[s0], shape_body[s1]
    p0 = transform_points(body_q, b0, c.rigid_contact_point0.numpy()[:count])
    p1 = transform_points(body_q, b1, c.rigid_contact_point1.numpy()[:count])
    sep = (np.einsum("ij,ij->i", c.rigid_contact_normal.numpy()[:count], p1 - p0)
           - c.rigid_contact_margin0.numpy()[:count] - c.rigid_contact_margin1.numpy()[:count])
    body_world = np.full(len(body_q), -1)
    body_part = np.full(len(body_q), -1)
    body_world[part_bodies.ravel()] = np.repeat(np.arange(worlds), n)
    body_part[part_bodies.ravel()] = np.tile(np.arange(n), worlds)
    nz = c.rigid_contact_normal.numpy()[:count, 2]  # the normal points from shape 0 to shape 1
    for b in (b0, b1):
        mine = (b >= 0) & (body_part[np.maximum(b, 0)] >= 0)
        np.add.at(counts, (body_world[b[mine]], body_part[b[mine]]), 1)
    near = (s0 >= 0) & (s1 >= 0) & (b0 >= 0) & (b1 >= 0) & (sep < tolerance_m) & (b0 != b1)
    near &= (body_part[np.maximum(b0, 0)] >= 0) & (body_part[np.maximum(b1, 0)] >= 0)
    touching = np.zeros_like(out)
    w, i, j = body_world[b0[near]], body_part[b0[near]], body_part[b1[near]]
    touching[w, i, j] = touching[w, j, i] = True
    ok = near & (np.abs(nz) >= min_normal_z)
    w, i, j, up = body_world[b0[ok]], body_part[b0[ok]], body_part[b1[ok]], nz[ok] > 0
    out[w[up], j[up], i[up]] = True  # 1 lies above 0: 1 rests on 0
    out[w[~up], i[~up], j[~up]] = True
    return out, counts, touching


def transform_points(body_q: np.ndarray, body: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Contact points [P, 3] given in the frames of ``body`` [P] (-1: the world, as Newton lists a
    static shape's points) moved into the world by ``body_q`` [B, 7] (position, quaternion xyzw) [m]."""
    from scipy.spatial.transform import Rotation

    out = np.array(points, dtype=np.float64)
    moving = body >= 0
    q = body_q[body[moving]]
    out[moving] = Rotation.from_quat(q[:, 3:]).apply(out[moving]) + q[:, :3]
    return out
