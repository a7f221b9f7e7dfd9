"""Depth of triangle meshes seen by an orthographic or a pinhole camera, by exact ray-triangle tests.

Triangle-major: one thread per (instance, triangle) tests the pixel-centre rays that fall in the
triangle's image footprint and keeps the nearest hit with an atomic min. For an orthographic or a
pinhole camera the ray through a pixel centre hits a triangle exactly when the pixel centre lies
in the projected triangle, so this equals per-pixel raycasting; it needs no BVH, which is what
makes it fast on a CPU where a Warp kernel runs as one serial loop.

Camera frame (OpenCV): x to the image's right, y down it, z along the optical axis; the camera's
pose comes as the world-to-camera transform (top-down: x along world +x, y along -y, z along -z;
an orthographic camera's rays run along its z). Pixel centres sit at integer (u, v); depth is the distance along the optical axis [m].
"""

import warp as wp

CAMERA_ORTHOGRAPHIC = wp.constant(0)
CAMERA_PINHOLE = wp.constant(1)


@wp.func
def _edge(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@wp.func
def _pixel_box(u0: float, v0: float, u1: float, v1: float, u2: float, v2: float, width: int, height: int) -> wp.vec4i:
    """The pixel centres (umin, umax, vmin, vmax) a triangle's bounding box holds, clipped to the image."""
    return wp.vec4i(
        wp.max(int(wp.ceil(wp.min(u0, wp.min(u1, u2)))), 0),
        wp.min(int(wp.floor(wp.max(u0, wp.max(u1, u2)))), width - 1),
        wp.max(int(wp.ceil(wp.min(v0, wp.min(v1, v2)))), 0),
        wp.min(int(wp.floor(wp.max(v0, wp.max(v1, v2)))), height - 1),
    )


@wp.func
def _weights(u0: float, v0: float, u1: float, v1: float, u2: float, v2: float, inv_area: float, px: float,
             py: float) -> wp.vec3:
    """Barycentric weights of the point (px, py); all >= -1e-6 inside, edges inclusive (a ray on a
    shared edge counts for both triangles: harmless for a min)."""
    w0 = _edge(u1, v1, u2, v2, px, py) * inv_area
    w1 = _edge(u2, v2, u0, v0, px, py) * inv_area
    return wp.vec3(w0, w1, 1.0 - w0 - w1)


@wp.func
def _inside(w: wp.vec3) -> bool:
    return w[0] >= -1.0e-6 and w[1] >= -1.0e-6 and w[2] >= -1.0e-6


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
    world_to_camera: wp.transform,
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
    c0 = wp.transform_point(world_to_camera, wp.transform_point(xf, vertices[faces[f, 0]]))
    c1 = wp.transform_point(world_to_camera, wp.transform_point(xf, vertices[faces[f, 1]]))
    c2 = wp.transform_point(world_to_camera, wp.transform_point(xf, vertices[faces[f, 2]]))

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
    box = _pixel_box(u0, v0, u1, v1, u2, v2, width, height)
    inv_area = 1.0 / area
    # Pinhole: depth of the hit of ray d = ((u-cx)/fx, (v-cy)/fy, 1) with the triangle's plane.
    n = wp.cross(c1 - c0, c2 - c0)
    n_dot_c0 = wp.dot(n, c0)
    for v in range(box[2], box[3] + 1):
        py = float(v)
        for u in range(box[0], box[1] + 1):
            px = float(u)
            w = _weights(u0, v0, u1, v1, u2, v2, inv_area, px, py)
            if _inside(w):
                z = float(0.0)
                if camera_kind == CAMERA_ORTHOGRAPHIC:
                    z = w[0] * c0[2] + w[1] * c1[2] + w[2] * c2[2]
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


@wp.kernel
def draw_height_triangles(
    # In:
    col: wp.array(dtype=float),
    row: wp.array(dtype=float),
    below: wp.array(dtype=float),
    faces: wp.array2d(dtype=wp.int32),
    # Out:
    depth_out: wp.array2d(dtype=float),
):
    """A triangle mesh given in a top-down map's coordinates (``col``, ``row`` [cells] and depth
    ``below`` the map's camera [m] per vertex) drawn into the map: the nearest depth at each cell
    centre the triangle covers, interpolated (orthographic: exact), by atomic min. The same
    arithmetic as ``render_depth``'s orthographic path."""
    t = wp.tid()
    i0 = faces[t, 0]
    i1 = faces[t, 1]
    i2 = faces[t, 2]
    u0 = col[i0]
    v0 = row[i0]
    u1 = col[i1]
    v1 = row[i1]
    u2 = col[i2]
    v2 = row[i2]
    area = _edge(u0, v0, u1, v1, u2, v2)
    if wp.abs(area) < 1.0e-12:
        return
    height = depth_out.shape[0]
    width = depth_out.shape[1]
    box = _pixel_box(u0, v0, u1, v1, u2, v2, width, height)
    inv_area = 1.0 / area
    for v in range(box[2], box[3] + 1):
        py = float(v)
        for u in range(box[0], box[1] + 1):
            w = _weights(u0, v0, u1, v1, u2, v2, inv_area, float(u), py)
            if _inside(w):
                z = w[0] * below[i0] + w[1] * below[i1] + w[2] * below[i2]
                if z > 0.0:
                    wp.atomic_min(depth_out, v, u, z)
