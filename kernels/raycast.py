"""Depth of triangle meshes seen by a top-down camera, by exact ray-triangle tests.

Triangle-major: one thread per (instance, triangle) tests the pixel-centre rays that fall in the
triangle's image footprint and keeps the nearest hit with an atomic min. For an orthographic or a
pinhole camera the ray through a pixel centre hits a triangle exactly when the pixel centre lies
in the projected triangle, so this equals per-pixel raycasting; it needs no BVH, which is what
makes it fast on a CPU where a Warp kernel runs as one serial loop.

Camera frame (OpenCV): x along world +x, y along world -y, z along world -z (looking down).
Pixel centres sit at integer (u, v); depth is the distance along the optical axis [m].
"""

import warp as wp

CAMERA_ORTHOGRAPHIC = wp.constant(0)
CAMERA_PINHOLE = wp.constant(1)


@wp.func
def _to_camera(p: wp.vec3, cam_pos: wp.vec3) -> wp.vec3:
    return wp.vec3(p[0] - cam_pos[0], cam_pos[1] - p[1], cam_pos[2] - p[2])


@wp.func
def _edge(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@wp.kernel
def render_depth(
    # In:
    vertices: wp.array(dtype=wp.vec3),
    faces: wp.array2d(dtype=wp.int32),
    tri_instance: wp.array(dtype=wp.int32),
    tri_face: wp.array(dtype=wp.int32),
    instance_body: wp.array(dtype=wp.int32),
    instance_local: wp.array(dtype=wp.transform),
    body_q: wp.array(dtype=wp.transform),
    camera_kind: int,
    cam_pos: wp.vec3,
    # orthographic: (pixel size [m], unused, (W-1)/2, (H-1)/2); pinhole: (fx, fy, cx, cy) [px]
    intrinsics: wp.vec4,
    near: float,
    write_ids: int,
    # Out:
    depth_out: wp.array2d(dtype=float),
    ids_out: wp.array2d(dtype=wp.int32),
):
    """Nearest hit depth per pixel (``write_ids`` 0, atomic min into ``depth_out``); then, launched
    again with ``write_ids`` 1 over the finished depth, the instance whose hit is that depth."""
    t = wp.tid()
    inst = tri_instance[t]
    f = tri_face[t]
    xf = instance_local[inst]
    b = instance_body[inst]
    if b >= 0:
        xf = wp.transform_multiply(body_q[b], xf)
    c0 = _to_camera(wp.transform_point(xf, vertices[faces[f, 0]]), cam_pos)
    c1 = _to_camera(wp.transform_point(xf, vertices[faces[f, 1]]), cam_pos)
    c2 = _to_camera(wp.transform_point(xf, vertices[faces[f, 2]]), cam_pos)

    height = depth_out.shape[0]
    width = depth_out.shape[1]
    u0 = float(0.0)
    v0 = float(0.0)
    u1 = float(0.0)
    v1 = float(0.0)
    u2 = float(0.0)
    v2 = float(0.0)
    if camera_kind == CAMERA_ORTHOGRAPHIC:
        s = intrinsics[0]
        u0 = c0[0] / s + intrinsics[2]
        v0 = c0[1] / s + intrinsics[3]
        u1 = c1[0] / s + intrinsics[2]
        v1 = c1[1] / s + intrinsics[3]
        u2 = c2[0] / s + intrinsics[2]
        v2 = c2[1] / s + intrinsics[3]
    else:
        if c0[2] <= near or c1[2] <= near or c2[2] <= near:
            return  # behind or at the camera: never the case for a camera above a tray
        u0 = intrinsics[0] * c0[0] / c0[2] + intrinsics[2]
        v0 = intrinsics[1] * c0[1] / c0[2] + intrinsics[3]
        u1 = intrinsics[0] * c1[0] / c1[2] + intrinsics[2]
        v1 = intrinsics[1] * c1[1] / c1[2] + intrinsics[3]
        u2 = intrinsics[0] * c2[0] / c2[2] + intrinsics[2]
        v2 = intrinsics[1] * c2[1] / c2[2] + intrinsics[3]

    area = _edge(u0, v0, u1, v1, u2, v2)
    if wp.abs(area) < 1.0e-12:
        return  # seen edge-on: no pixel-centre ray hits its inside
    umin = wp.max(int(wp.ceil(wp.min(u0, wp.min(u1, u2)))), 0)
    umax = wp.min(int(wp.floor(wp.max(u0, wp.max(u1, u2)))), width - 1)
    vmin = wp.max(int(wp.ceil(wp.min(v0, wp.min(v1, v2)))), 0)
    vmax = wp.min(int(wp.floor(wp.max(v0, wp.max(v1, v2)))), height - 1)
    inv_area = 1.0 / area
    # Pinhole: depth of the hit of ray d = ((u-cx)/fx, (v-cy)/fy, 1) with the triangle's plane.
    n = wp.cross(c1 - c0, c2 - c0)
    n_dot_c0 = wp.dot(n, c0)
    eps = -1.0e-6  # inclusive edges: a ray on a shared edge counts for both (harmless for a min)
    for v in range(vmin, vmax + 1):
        py = float(v)
        for u in range(umin, umax + 1):
            px = float(u)
            w0 = _edge(u1, v1, u2, v2, px, py) * inv_area
            w1 = _edge(u2, v2, u0, v0, px, py) * inv_area
            w2 = 1.0 - w0 - w1
            if w0 >= eps and w1 >= eps and w2 >= eps:
                z = float(0.0)
                if camera_kind == CAMERA_ORTHOGRAPHIC:
                    z = w0 * c0[2] + w1 * c1[2] + w2 * c2[2]
                else:
                    dx = (px - intrinsics[2]) / intrinsics[0]
                    dy = (py - intrinsics[3]) / intrinsics[1]
                    denom = n[0] * dx + n[1] * dy + n[2]
                    if wp.abs(denom) > 1.0e-20:
                        z = n_dot_c0 / denom
                if z > 0.0:
                    if write_ids == 0:
                        wp.atomic_min(depth_out, v, u, z)
                    elif z == depth_out[v, u]:  # the same arithmetic as the first pass: exact
                        ids_out[v, u] = inst
