# A wider, stronger jaw that opens to a fixed 60 mm
finger_thickness_m: 0.01
finger_width_m: 0.025
finger_length_m: 0.07
max_opening_m: 0.085
opening_m: 0.06            # null: the part's largest extent + opening_margin_m
opening_margin_m: 0.01
close_speed_m_s: 0.1
grip_force_n: 40.0         # per finger
closing: parallel          # or independent (each finger stops at its own first touch)
finger_mass_kg: 0.12
force_rise_s: 0.02
palm_size_m: [0.11, 0.05, 0.04]
palm_offset_m: [0.0, 0.0, 0.0]
friction: 1.0
