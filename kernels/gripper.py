"""Parallel-jaw gripper: a per-world state machine that drives two kinematic finger bodies.

Phases: descend vertically to a target height (stop early when a finger touches something),
close each finger until it touches, then press each finger ``squeeze_m`` into what it touches
(and keep it there, like a force-limited gripper) while squeezing, lifting and holding; done. Everything runs
on the device, one thread per world, so no host round trip is needed between steps.
"""

import warp as wp

PHASE_DESCEND = wp.constant(0)
PHASE_CLOSE = wp.constant(1)
PHASE_SQUEEZE = wp.constant(2)
PHASE_LIFT = wp.constant(3)
PHASE_HOLD = wp.constant(4)
PHASE_DONE = wp.constant(5)


@wp.struct
class GripperParams:
    finger_thickness_m: float  # along the closing axis
    finger_width_m: float  # across it
    finger_length_m: float  # vertical
    descend_speed_m_s: float
    close_speed_m_s: float
    lift_speed_m_s: float
    touch_tol_m: float  # a finger "touches" below this separation
    squeeze_m: float  # contact depth each finger keeps once both touch
    squeeze_hold_s: float
    squeeze_timeout_s: float
    grip_time_constant_s: float  # of the finger's approach to its contact depth
    lift_m: float
    hold_s: float
    close_timeout_s: float


@wp.func
def _finger_pose(x: float, y: float, yaw: float, z_tip: float, half_open: float, side: float, p: GripperParams):
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    r = side * (half_open + 0.5 * p.finger_thickness_m)
    pos = wp.vec3(x + r * c, y + r * s, z_tip + 0.5 * p.finger_length_m)
    return wp.transform(pos, wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw))


@wp.kernel
def gripper_step(
    # In:
    params: GripperParams,
    dt: float,
    finger_sep: wp.array(dtype=float),
    finger_body: wp.array(dtype=wp.int32),
    grasp_x: wp.array(dtype=float),
    grasp_y: wp.array(dtype=float),
    grasp_yaw: wp.array(dtype=float),
    z_target: wp.array(dtype=float),
    # In/out (per world, fingers per world * 2 + side):
    phase: wp.array(dtype=wp.int32),
    phase_time: wp.array(dtype=float),
    z_tip: wp.array(dtype=float),
    half_open: wp.array(dtype=float),
    z_lift_end: wp.array(dtype=float),
    blocked: wp.array(dtype=wp.int32),
    grip_opening: wp.array(dtype=float),
    lift_end_flag: wp.array(dtype=wp.int32),
    z_stop: wp.array(dtype=float),
    # Out:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
):
    w = wp.tid()
    ph = phase[w]
    t = phase_time[w] + dt
    z = z_tip[w]
    vz = float(0.0)
    ho0 = half_open[2 * w]
    ho1 = half_open[2 * w + 1]
    v0 = float(0.0)  # inward speed of finger 0 and 1 [m/s]
    v1 = float(0.0)
    touch0 = finger_sep[2 * w] < params.touch_tol_m
    touch1 = finger_sep[2 * w + 1] < params.touch_tol_m
    lift_end_flag[w] = 0
    next_ph = ph

    if ph == PHASE_DESCEND:
        if (touch0 or touch1) and z > z_target[w] + 0.001:
            blocked[w] = 1
            next_ph = PHASE_CLOSE
        elif z - params.descend_speed_m_s * dt <= z_target[w]:
            vz = (z_target[w] - z) / dt
            z = z_target[w]
            next_ph = PHASE_CLOSE
        else:
            vz = -params.descend_speed_m_s
            z = z + vz * dt
    elif ph == PHASE_CLOSE:
        step = params.close_speed_m_s * dt
        if not touch0 and ho0 > 0.0:
            v0 = wp.min(params.close_speed_m_s, ho0 / dt)
        if not touch1 and ho1 > 0.0:
            v1 = wp.min(params.close_speed_m_s, ho1 / dt)
        if touch0 and touch1:
            grip_opening[w] = ho0 + ho1
            v0 = 0.0
            v1 = 0.0
            next_ph = PHASE_SQUEEZE
        elif (ho0 <= step and ho1 <= step) or t > params.close_timeout_s:
            grip_opening[w] = ho0 + ho1  # closed on nothing (or stalled): lift anyway, a miss
            next_ph = PHASE_LIFT
            z_lift_end[w] = z + params.lift_m
    elif ph == PHASE_SQUEEZE:
        # Lift once both fingers press at least half the contact depth (the grip has settled),
        # or at the timeout: XPBD's friction moves a part at most mu x the contact correction a step.
        pressed = finger_sep[2 * w] < -0.5 * params.squeeze_m and finger_sep[2 * w + 1] < -0.5 * params.squeeze_m
        if (t > params.squeeze_hold_s and pressed) or t > params.squeeze_timeout_s:
            next_ph = PHASE_LIFT
            z_lift_end[w] = z + params.lift_m
    elif ph == PHASE_LIFT:
        vz = wp.min(params.lift_speed_m_s, (z_lift_end[w] - z) / dt)
        z = z + vz * dt
        if z >= z_lift_end[w] - 1.0e-7:
            lift_end_flag[w] = 1
            next_ph = PHASE_HOLD
    elif ph == PHASE_HOLD:
        if t > params.hold_s:
            next_ph = PHASE_DONE
    if ph >= PHASE_SQUEEZE and ph <= PHASE_HOLD:
        # Grip like a force-limited gripper: keep each finger pressed squeeze_m into what it
        # touches, so the grip holds while the part turns or settles between the fingers.
        # Proportional, not bang-bang: a finger rushing in kicks a part out of a corner grasp.
        e0 = finger_sep[2 * w] + params.squeeze_m
        e1 = finger_sep[2 * w + 1] + params.squeeze_m
        if e0 > 0.0 and ho0 > 0.0:
            v0 = wp.min(wp.min(params.close_speed_m_s, e0 / params.grip_time_constant_s), ho0 / dt)
        if e1 > 0.0 and ho1 > 0.0:
            v1 = wp.min(wp.min(params.close_speed_m_s, e1 / params.grip_time_constant_s), ho1 / dt)

    ho0 = ho0 - v0 * dt
    ho1 = ho1 - v1 * dt
    if next_ph != ph:
        t = 0.0
        if ph == PHASE_DESCEND:
            z_stop[w] = z
    phase[w] = next_ph
    phase_time[w] = t
    z_tip[w] = z
    half_open[2 * w] = ho0
    half_open[2 * w + 1] = ho1

    yaw = grasp_yaw[w]
    axis = wp.vec3(wp.cos(yaw), wp.sin(yaw), 0.0)
    b0 = finger_body[2 * w]
    b1 = finger_body[2 * w + 1]
    body_q[b0] = _finger_pose(grasp_x[w], grasp_y[w], yaw, z, ho0, 1.0, params)
    body_q[b1] = _finger_pose(grasp_x[w], grasp_y[w], yaw, z, ho1, -1.0, params)
    up = wp.vec3(0.0, 0.0, vz)
    zero = wp.vec3(0.0, 0.0, 0.0)
    body_qd[b0] = wp.spatial_vector(up - v0 * axis, zero)
    body_qd[b1] = wp.spatial_vector(up + v1 * axis, zero)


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
