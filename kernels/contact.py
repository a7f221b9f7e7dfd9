"""Signed separations from Newton's contact list: gripper touches and deep penetrations.

Newton's list holds speculative pairs inside the rigid gap too, so "a contact exists" is not
"touching": the separation ``n . (p1 - p0) - margin0 - margin1`` [m] (positive apart) is.
"""

import warp as wp


@wp.kernel
def contact_separations(
    # In:
    contact_count: wp.array(dtype=wp.int32),
    shape0: wp.array(dtype=wp.int32),
    shape1: wp.array(dtype=wp.int32),
    point0: wp.array(dtype=wp.vec3),
    point1: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    margin0: wp.array(dtype=float),
    margin1: wp.array(dtype=float),
    shape_body: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    shape_finger: wp.array(dtype=wp.int32),
    shape_part: wp.array(dtype=wp.int32),
    shape_world: wp.array(dtype=wp.int32),
    # Out:
    gripper_sep_out: wp.array(dtype=float),
    world_part_sep_out: wp.array(dtype=float),
    peak_count_out: wp.array(dtype=wp.int32),
):
    """Per gripper slot: least separation to anything. Per world: least separation of a part from
    anything (another part, the tray, a finger or the palm).

    ``shape_finger[s]`` is the gripper slot (``kernels/gripper.py``: world * 3 + 0, 1 the fingers,
    + 2 the palm) of a gripper shape, else -1;
    ``shape_part[s]`` is 1 for a part's collision shape. Outputs must be filled with a large value.
    ``peak_count_out[0]`` keeps the most contacts any step has asked for (a full buffer reads as
    its capacity or more).
    """
    i = wp.tid()
    if i == 0:
        wp.atomic_max(peak_count_out, 0, contact_count[0])
    if i >= contact_count[0]:
        return
    s0 = shape0[i]
    s1 = shape1[i]
    if s0 < 0 or s1 < 0:
        return
    p0 = point0[i]
    p1 = point1[i]
    b0 = shape_body[s0]
    b1 = shape_body[s1]
    if b0 >= 0:
        p0 = wp.transform_point(body_q[b0], p0)
    if b1 >= 0:
        p1 = wp.transform_point(body_q[b1], p1)
    sep = wp.dot(normal[i], p1 - p0) - margin0[i] - margin1[i]
    f0 = shape_finger[s0]
    f1 = shape_finger[s1]
    if f0 >= 0 and f1 >= 0:
        return  # the gripper against itself (its fingers nearly closed)
    if f0 >= 0:
        wp.atomic_min(gripper_sep_out, f0, sep)
    if f1 >= 0:
        wp.atomic_min(gripper_sep_out, f1, sep)
    if shape_part[s0] == 1 or shape_part[s1] == 1:
        wp.atomic_min(world_part_sep_out, shape_world[s0], sep)
