"""Signed separations from Newton's contact list: gripper touches and deep penetrations.

Newton's list holds speculative pairs inside the rigid gap too, so "a contact exists" is not
"touching": the separation ``n . (p1 - p0) - margin0 - margin1`` [m] (positive apart) is.
"""

import warp as wp


@wp.func
def _separation(p0: wp.vec3, p1: wp.vec3, n: wp.vec3, margins: float, b0: int, b1: int,
                body_q: wp.array(dtype=wp.transform)):
    """A contact's signed separation [m]: its points in the world (body frames, -1 the world's), apart along the normal."""
    a = p0
    b = p1
    if b0 >= 0:
        a = wp.transform_point(body_q[b0], p0)
    if b1 >= 0:
        b = wp.transform_point(body_q[b1], p1)
    return wp.dot(n, b - a) - margins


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
    sep = _separation(point0[i], point1[i], normal[i], margin0[i] + margin1[i], shape_body[s0], shape_body[s1], body_q)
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


@wp.kernel
def deep_contacts(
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
    shape_world: wp.array(dtype=wp.int32),
    world_tag: wp.array(dtype=wp.int32),
    depth_m: float,
    # Out:
    shapes_out: wp.array2d(dtype=wp.int32),
    separation_out: wp.array(dtype=float),
    tag_out: wp.array(dtype=wp.int32),
    count_out: wp.array(dtype=wp.int32),
):
    """Every contact whose shapes overlap deeper than ``depth_m`` [m]: its two shapes, separation
    [m] and its world's ``world_tag`` (e.g. the gripper's phase), appended at ``count_out[0]``
    (counted past the arrays' length, stored up to it)."""
    i = wp.tid()
    if i >= contact_count[0]:
        return
    s0 = shape0[i]
    s1 = shape1[i]
    if s0 < 0 or s1 < 0:
        return
    sep = _separation(point0[i], point1[i], normal[i], margin0[i] + margin1[i], shape_body[s0], shape_body[s1], body_q)
    if sep < -depth_m:
        k = wp.atomic_add(count_out, 0, 1)
        if k < separation_out.shape[0]:
            shapes_out[k, 0] = s0
            shapes_out[k, 1] = s1
            separation_out[k] = sep
            w = shape_world[s0]
            if w < 0:
                w = shape_world[s1]
            tag_out[k] = -1
            if w >= 0:
                tag_out[k] = world_tag[w]
