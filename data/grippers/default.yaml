# The default gripper of warpick (warpick.Gripper()): a parallel jaw, 20 N per finger.
finger_thickness_m: 0.008
finger_width_m: 0.02
finger_length_m: 0.06
max_opening_m: 0.07
opening_m: null
opening_margin_m: 0.01
close_speed_m_s: 0.1
grip_force_n: 20.0
closing: parallel
finger_mass_kg: 0.1
force_rise_s: 0.02
palm_size_m: [0.1, 0.04, 0.03]
palm_offset_m: [0.0, 0.0, 0.0]
friction: 1.0
