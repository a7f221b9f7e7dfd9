"""Parallel-jaw gripper: a per-world state machine driving a kinematic palm and two dynamic fingers.

The palm is moved kinematically (the robot): it descends vertically to a target height (stopping
early when a finger or the palm touches something), waits while the fingers close and squeeze,
lifts with a bounded acceleration, and holds. The fingers are dynamic bodies on prismatic joints
of the palm (coupled by a mimic relation in ``parallel`` closing); each is driven by a velocity
loop whose force along the closing axis never exceeds the grip force: it closes at the closing
speed in free space and presses with at most ``grip_force_n`` once it meets resistance. Everything
runs on the device, one thread per world, so no host round trip is needed between steps.

``free_steps`` counts the steps in a row that the lifting or holding gripper has been clear of
everything: once it holds nothing, what is still below the lifted height stays there, so the
trial's outcome is decided (:class:`~warpick.pick.TrialRunner` may end it early).

Separation slots per world (``sep``): ``3 w + 0`` and ``3 w + 1`` the fingers (side +1, -1),
``3 w + 2`` the palm.
"""

import warp as wp

PHASE_DESCEND = wp.constant(0)
PHASE_CLOSE = wp.constant(1)
PHASE_SQUEEZE = wp.constant(2)
PHASE_LIFT = wp.constant(3)
PHASE_HOLD = wp.constant(4)
PHASE_DONE = wp.constant(5)

BLOCKED_FINGER = wp.constant(1)
BLOCKED_PALM = wp.constant(2)


@wp.struct
class GripperParams:
    finger_thickness_m: float  # along the closing axis
    finger_length_m: float  # vertical
    max_opening_m: float
    palm_height_m: float
    palm_offset_m: wp.vec3  # the palm box centre from its place centred on the fingers' tops
    finger_mass_kg: float
    grip_force_n: float  # per finger, the force limit
    force_rise_s: float  # time for a stalled finger's force to rise to the limit
    independent: int  # 1: each finger stops at its own first touch until both touch
    descend_speed_m_s: float
    close_speed_m_s: float
    lift_speed_m_s: float
    lift_accel_m_s2: float
    touch_tol_m: float  # a finger or the palm "touches" below this separation
    closed_tol_m: float  # a finger this close to its stop has closed on nothing
    squeeze_hold_s: float
    lift_m: float
    hold_s: float
    close_timeout_s: float
    free_sep_m: float  # lifting or holding, the gripper holds nothing while every box is this clear of everything


@wp.func
def palm_pose(x: float, y: float, yaw: float, z_tip: float, p: GripperParams):
    """The palm's pose [m] for finger tips at ``z_tip`` below the gripper centre ``(x, y)``."""
    q = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    centre = wp.vec3(x, y, z_tip + p.finger_length_m + 0.5 * p.palm_height_m)
    return wp.transform(centre + wp.quat_rotate(q, p.palm_offset_m), q)


@wp.func
def _servo(v_cmd: float, v: float, integral: float, p: GripperParams, dt: float):
    """A force-limited velocity loop: (new integral, force) [N] for command and speed [m/s]."""
    gain = p.grip_force_n / (p.close_speed_m_s * p.force_rise_s)
    i = wp.clamp(integral + gain * (v_cmd - v) * dt, -p.grip_force_n, p.grip_force_n)
    f = wp.clamp(i + p.finger_mass_kg * (v_cmd - v) / dt, -p.grip_force_n, p.grip_force_n)
    return wp.vec2(i, f)


@wp.kernel
def gripper_step(
    # In:
    params: GripperParams,
    dt: float,
    sep: wp.array(dtype=float),
    palm_body: wp.array(dtype=wp.int32),
    finger_body: wp.array(dtype=wp.int32),
    grasp_x: wp.array(dtype=float),
    grasp_y: wp.array(dtype=float),
    grasp_yaw: wp.array(dtype=float),
    z_target: wp.array(dtype=float),
    # In/out (per world; per finger slot world * 2 + side index):
    phase: wp.array(dtype=wp.int32),
    phase_time: wp.array(dtype=float),
    z_tip: wp.array(dtype=float),
    vz_palm: wp.array(dtype=float),
    z_lift_end: wp.array(dtype=float),
    blocked: wp.array(dtype=wp.int32),
    grip_opening: wp.array(dtype=float),
    lift_end_flag: wp.array(dtype=wp.int32),
    z_stop: wp.array(dtype=float),
    force_integral: wp.array(dtype=float),
    free_steps: wp.array(dtype=wp.int32),
    # Out:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    w = wp.tid()
    ph = phase[w]
    if ph == PHASE_DONE:
        return
    t = phase_time[w] + dt
    z = z_tip[w]
    vz = float(0.0)
    yaw = grasp_yaw[w]
    axis = wp.vec3(wp.cos(yaw), wp.sin(yaw), 0.0)
    pb = palm_body[w]
    rot = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    palm_pos = wp.transform_get_translation(body_q[pb]) - wp.quat_rotate(rot, params.palm_offset_m)  # the centre
    palm_v = wp.spatial_top(body_qd[pb])
    b0 = finger_body[2 * w]
    b1 = finger_body[2 * w + 1]
    # Each finger's half opening (inner face to the centre) and closing speed [m, m/s].
    half_t = 0.5 * params.finger_thickness_m
    ho0 = wp.dot(wp.transform_get_translation(body_q[b0]) - palm_pos, axis) - half_t
    ho1 = -wp.dot(wp.transform_get_translation(body_q[b1]) - palm_pos, axis) - half_t
    v0 = -wp.dot(wp.spatial_top(body_qd[b0]) - palm_v, axis)
    v1 = wp.dot(wp.spatial_top(body_qd[b1]) - palm_v, axis)
    touch0 = sep[3 * w] < params.touch_tol_m
    touch1 = sep[3 * w + 1] < params.touch_tol_m
    touch_palm = sep[3 * w + 2] < params.touch_tol_m
    lift_end_flag[w] = 0
    # Steps in a row that the lifting (or holding) gripper has touched nothing: it holds nothing.
    f = params.free_sep_m
    if (ph == PHASE_LIFT or ph == PHASE_HOLD) and sep[3 * w] > f and sep[3 * w + 1] > f and sep[3 * w + 2] > f:
        free_steps[w] = free_steps[w] + 1
    else:
        free_steps[w] = 0
    next_ph = ph
    cmd0 = float(0.0)  # commanded closing speed of each finger [m/s]
    cmd1 = float(0.0)

    if ph == PHASE_DESCEND:
        if (touch0 or touch1 or touch_palm) and z > z_target[w] + 0.001:
            if touch_palm:
                blocked[w] = BLOCKED_PALM
            else:
                blocked[w] = BLOCKED_FINGER
            next_ph = PHASE_CLOSE
        elif z - params.descend_speed_m_s * dt <= z_target[w]:
            vz = (z_target[w] - z) / dt
            z = z_target[w]
            next_ph = PHASE_CLOSE
        else:
            vz = -params.descend_speed_m_s
            z = z + vz * dt
    elif ph == PHASE_CLOSE:
        cmd0 = params.close_speed_m_s
        cmd1 = params.close_speed_m_s
        if params.independent == 1 and not (touch0 and touch1):
            if touch0:
                cmd0 = 0.0
            if touch1:
                cmd1 = 0.0
        if touch0 and touch1:
            next_ph = PHASE_SQUEEZE
        elif (ho0 <= params.closed_tol_m and ho1 <= params.closed_tol_m) or t > params.close_timeout_s:
            grip_opening[w] = ho0 + ho1  # closed on nothing (or stalled): lift anyway, a miss
            next_ph = PHASE_LIFT
            z_lift_end[w] = z + params.lift_m
    elif ph == PHASE_SQUEEZE:
        cmd0 = params.close_speed_m_s
        cmd1 = params.close_speed_m_s
        if t > params.squeeze_hold_s:
            grip_opening[w] = ho0 + ho1
            next_ph = PHASE_LIFT
            z_lift_end[w] = z + params.lift_m
    elif ph == PHASE_LIFT:
        cmd0 = params.close_speed_m_s
        cmd1 = params.close_speed_m_s
        left = z_lift_end[w] - z
        # Accelerate, cruise, brake: no step change of speed (it would shake the part loose).
        vz = wp.min(wp.min(params.lift_speed_m_s, vz_palm[w] + params.lift_accel_m_s2 * dt),
                    wp.sqrt(2.0 * params.lift_accel_m_s2 * wp.max(left, 0.0)) + params.lift_accel_m_s2 * dt)
        vz = wp.min(vz, left / dt)
        z = z + vz * dt
        if z >= z_lift_end[w] - 1.0e-6:
            lift_end_flag[w] = 1
            next_ph = PHASE_HOLD
            vz = 0.0
    elif ph == PHASE_HOLD:
        cmd0 = params.close_speed_m_s
        cmd1 = params.close_speed_m_s
        if t > params.hold_s:
            next_ph = PHASE_DONE

    s0 = wp.vec2(0.0, 0.0)  # (integral, force) of each finger's drive: none while descending
    s1 = wp.vec2(0.0, 0.0)
    if ph != PHASE_DESCEND:
        s0 = _servo(cmd0, v0, force_integral[2 * w], params, dt)
        s1 = _servo(cmd1, v1, force_integral[2 * w + 1], params, dt)
    force_integral[2 * w] = s0[0]
    force_integral[2 * w + 1] = s1[0]
    zero = wp.vec3(0.0, 0.0, 0.0)
    body_f[b0] = body_f[b0] + wp.spatial_vector(-s0[1] * axis, zero)
    body_f[b1] = body_f[b1] + wp.spatial_vector(s1[1] * axis, zero)

    if next_ph != ph:
        t = 0.0
        if ph == PHASE_DESCEND:
            z_stop[w] = z
    phase[w] = next_ph
    phase_time[w] = t
    z_tip[w] = z
    vz_palm[w] = vz
    body_q[pb] = palm_pose(grasp_x[w], grasp_y[w], yaw, z, params)
    body_qd[pb] = wp.spatial_vector(wp.vec3(0.0, 0.0, vz), zero)


@wp.kernel
def record_lift_heights(
    # In:
    lift_end_flag: wp.array(dtype=wp.int32),
    body_world: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    # Out:
    z_at_lift_end_out: wp.array(dtype=float),
):
    """Copy each body's height [m] when its world's lift ends (for telling slips from misses)."""
    b = wp.tid()
    if lift_end_flag[body_world[b]] == 1:
        z_at_lift_end_out[b] = wp.transform_get_translation(body_q[b])[2]
