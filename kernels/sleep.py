"""Sleeping parts: a settled pile held at rest until something disturbs it.

XPBD's friction is limited by each iteration's normal correction, so a settled heap keeps creeping
(measured on the default stacked bins at 10 iterations: the median part slides 4-5 mm in 1.3 s,
some 4 cm; at 30, 32-45 of 69 parts still moved more than 2 mm). Real parts in a bin do not move
until touched. As in other rigid-body engines (Bullet's and PhysX's deactivation), a sleeping part
is held still, as a kinematic body at zero velocity, until it is woken:

- by contact: an awake body touches it (Newton's contact list, speculative pairs included)
  moving faster than the wake speed at the contact point;
- by a gripper box (finger, palm) coming near it: kinematic-kinematic pairs are not collided, so
  sleeping parts and the kinematic gripper are tested here, bounding sphere against box.

A woken part falls asleep again once it has come to rest away from the gripper (its speed,
angular speed times its radius included, below a rest speed for a number of steps in a row, and
its bounding sphere farther than a margin from every gripper box): a heap disturbed by a grasp
settles back and costs nothing more, as Bullet's and PhysX's deactivation does. Sleeping parts never collide with each other or with the tray (Newton
filters pairs of immovable bodies), which is most of a trial's contact work.
"""

import warp as wp


@wp.func
def _velocity_at(qd: wp.spatial_vector, com_world: wp.vec3, point: wp.vec3) -> wp.vec3:
    return wp.spatial_top(qd) + wp.cross(wp.spatial_bottom(qd), point - com_world)


@wp.func
def _box_distance(X: wp.transform, half: wp.vec3, point: wp.vec3) -> float:
    """Distance [m] from a point to a box of half extents ``half`` about the origin of pose ``X``."""
    local = wp.transform_point(wp.transform_inverse(X), point)
    d = wp.vec3(wp.max(wp.abs(local[0]) - half[0], 0.0), wp.max(wp.abs(local[1]) - half[1], 0.0),
                wp.max(wp.abs(local[2]) - half[2], 0.0))
    return wp.length(d)


@wp.kernel
def wake_on_contact(
    # In:
    contact_count: wp.array(dtype=wp.int32),
    shape0: wp.array(dtype=wp.int32),
    shape1: wp.array(dtype=wp.int32),
    point0: wp.array(dtype=wp.vec3),
    point1: wp.array(dtype=wp.vec3),
    shape_body: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_com: wp.array(dtype=wp.vec3),
    wake_speed: float,
    # In/out:
    asleep: wp.array(dtype=wp.int32),
):
    """Wake a sleeping body that an awake body touches faster than ``wake_speed`` [m/s]."""
    i = wp.tid()
    if i >= contact_count[0]:
        return
    s0 = shape0[i]
    s1 = shape1[i]
    if s0 < 0 or s1 < 0:
        return
    b0 = shape_body[s0]
    b1 = shape_body[s1]
    if b0 < 0 or b1 < 0:
        return
    a0 = asleep[b0]
    a1 = asleep[b1]
    if a0 == a1:
        return
    mover = b0
    sleeper = b1
    p = point0[i]
    if a0 == 1:
        mover = b1
        sleeper = b0
        p = point1[i]
    X = body_q[mover]
    v = _velocity_at(body_qd[mover], wp.transform_point(X, body_com[mover]), wp.transform_point(X, p))
    if wp.length(v) > wake_speed:
        asleep[sleeper] = 0


@wp.kernel
def wake_near_boxes(
    # In:
    body_q: wp.array(dtype=wp.transform),
    body_radius: wp.array(dtype=float),
    first_box_body: wp.array(dtype=wp.int32),
    box_count: int,
    box_half: wp.array(dtype=wp.vec3),
    margin: float,
    # In/out:
    asleep: wp.array(dtype=wp.int32),
):
    """Wake a sleeping body whose bounding sphere comes within ``margin`` [m] of a gripper box.

    Body ``b`` is tested against bodies ``first_box_body[b] + k`` for k < ``box_count`` (its
    world's gripper boxes, of half extents ``box_half[k]`` [m] about their body origin);
    ``first_box_body[b] < 0`` never wakes this way. ``body_radius[b]`` bounds the body's
    collision shapes about its origin [m].
    """
    b = wp.tid()
    first = first_box_body[b]
    if asleep[b] == 0 or first < 0:
        return
    centre = wp.transform_get_translation(body_q[b])
    reach = body_radius[b] + margin
    for k in range(box_count):
        if _box_distance(body_q[first + k], box_half[k], centre) < reach:
            asleep[b] = 0


@wp.kernel
def fall_asleep(
    # In:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_radius: wp.array(dtype=float),
    sleeps: wp.array(dtype=wp.int32),
    first_box_body: wp.array(dtype=wp.int32),
    box_count: int,
    box_half: wp.array(dtype=wp.vec3),
    margin: float,
    rest_speed: float,
    rest_steps_needed: int,
    # In/out:
    rest_steps: wp.array(dtype=wp.int32),
    asleep: wp.array(dtype=wp.int32),
):
    """Put an awake body to sleep after ``rest_steps_needed`` steps in a row slower than
    ``rest_speed`` [m/s] (linear speed plus angular speed times ``body_radius``) with its bounding
    sphere farther than ``margin`` [m] from each of its world's gripper boxes (as in
    :func:`wake_near_boxes`)."""
    b = wp.tid()
    first = first_box_body[b]
    if sleeps[b] == 0 or asleep[b] == 1 or first < 0:
        return
    qd = body_qd[b]
    r = body_radius[b]
    if wp.length(wp.spatial_top(qd)) + wp.length(wp.spatial_bottom(qd)) * r > rest_speed:
        rest_steps[b] = 0
        return
    centre = wp.transform_get_translation(body_q[b])
    for k in range(box_count):
        if _box_distance(body_q[first + k], box_half[k], centre) < r + margin:
            rest_steps[b] = 0
            return
    n = rest_steps[b] + 1
    if n >= rest_steps_needed:
        asleep[b] = 1
        n = 0
    rest_steps[b] = n


@wp.kernel
def apply_sleep(
    # In:
    asleep: wp.array(dtype=wp.int32),
    sleeps: wp.array(dtype=wp.int32),
    # Out:
    body_flags: wp.array(dtype=wp.int32),
    body_qd: wp.array(dtype=wp.spatial_vector),
):
    """Bodies that may sleep (``sleeps[b]`` = 1): kinematic at rest while asleep, dynamic once awake."""
    b = wp.tid()
    if sleeps[b] == 0:
        return
    if asleep[b] == 1:
        body_flags[b] = 2  # newton.BodyFlags.KINEMATIC
        body_qd[b] = wp.spatial_vector(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        body_flags[b] = 1  # newton.BodyFlags.DYNAMIC


@wp.kernel
def box_tray_separations(
    # In:
    body_q: wp.array(dtype=wp.transform),
    box_body: wp.array(dtype=wp.int32),
    box_half: wp.array(dtype=wp.vec3),
    box_slot: wp.array(dtype=wp.int32),
    inner_half_x: float,
    inner_half_y: float,
    wall_height: float,
    # In/out:
    sep_out: wp.array(dtype=float),
):
    """Least separation [m] of each gripper box (palm, fingers) from the tray's floor and walls.

    Newton does not collide kinematic bodies with static ones once pairs of immovable bodies are
    filtered, so the gripper's touches of the tray are found here: box ``i`` (body
    ``box_body[i]``, half extents ``box_half[i]``) against the floor (z < 0) and each wall
    (beyond the interior's half sizes, below the wall's top), by separating axes; the result is
    min-ed into ``sep_out[box_slot[i]]``.
    """
    i = wp.tid()
    X = body_q[box_body[i]]
    h = box_half[i]
    lo = wp.vec3(1.0e9, 1.0e9, 1.0e9)
    hi = wp.vec3(-1.0e9, -1.0e9, -1.0e9)
    for c in range(8):
        sx = float(1.0)
        sy = float(1.0)
        sz = float(1.0)
        if c % 2 == 1:
            sx = -1.0
        if (c // 2) % 2 == 1:
            sy = -1.0
        if c // 4 == 1:
            sz = -1.0
        p = wp.transform_point(X, wp.vec3(sx * h[0], sy * h[1], sz * h[2]))
        lo = wp.min(lo, p)
        hi = wp.max(hi, p)
    above_walls = lo[2] - wall_height
    sep = lo[2]  # floor
    sep = wp.min(sep, wp.max(inner_half_x - hi[0], above_walls))
    sep = wp.min(sep, wp.max(inner_half_x + lo[0], above_walls))
    sep = wp.min(sep, wp.max(inner_half_y - hi[1], above_walls))
    sep = wp.min(sep, wp.max(inner_half_y + lo[1], above_walls))
    wp.atomic_min(sep_out, box_slot[i], sep)
