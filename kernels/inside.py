"""Point-in-solid test against a closed triangle mesh (used for the approximation's quality figures)."""

import warp as wp


@wp.kernel
def points_inside_mesh(
    # In:
    mesh_id: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    # Out:
    inside_out: wp.array(dtype=wp.int32),
):
    """inside_out[i] = 1 where points[i] lies inside the mesh (generalised winding number > 0.5)."""
    i = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh_id, points[i], max_dist, 2.0, 0.5)
    inside = int(0)
    if q.result:
        if q.sign < 0.0:
            inside = 1
    inside_out[i] = inside
