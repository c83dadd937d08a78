# Patient file: subject2, 65.0 kg, 1.70 m (one of the paper's three test subjects).
# Load with: ros2 run exo_ros <node> --ros-args --params-file subject2_65kg_170cm.yaml
# Anatomical SI units: knee flexion and ankle dorsiflexion in rad (0 = straight leg, foot at a
# right angle), rad/s, N·m. Validated by exo_ros.patient.validate_patient at every node's start.
/**:
  ros__parameters:
    patient:
      id: "subject2"             # pseudonym only: no names or dates of birth in session files
      mass_kg: 65.0
      height_m: 1.70
      side: "right"            # the injured (slave) leg
      segment_table: "paper"  # paper | winter | de_leva_male | de_leva_female
      thigh_pitch: 0.0        # rad, thigh above horizontal: 0 = seated therapy posture
    added_mass:               # exoskeleton mass carried by each link, kg
      shank_kg: 0.13
      foot_kg: 0.70
    friction:                 # viscous joint friction, N·m·s/rad
      knee: 0.3
      ankle: 0.3
    joint_limits:
      knee:
        min_position: 0.0         # 0 deg, straight
        max_position: 2.0944      # 120 deg flexion
        max_velocity: 2.0
        max_effort: 15.0
      ankle:
        min_position: -0.6981     # 40 deg plantarflexion
        max_position: 0.3491      # 20 deg dorsiflexion
        max_velocity: 2.0
        max_effort: 15.0
