# The device: CAN bus, motor models and ids, joint <-> motor mapping. Separate from the patient
# files (config/patients/): one device, many patients. Read by can_driver, sim_plant, master_leg
# and exo_controller with --ros-args --params-file; validated by exo_ros.device.
#
# Sign and zero: joint = direction * (motor - zero_offset) / joint_gear, in anatomical joint
# angles (knee flexion, ankle dorsiflexion). Check both on the bench before strapping anyone in.
#
# Temperature: can_driver needs it in every reply (8-byte replies) and refuses to run a motor
# whose firmware sends 6-byte replies (no temperature, no error code), unless that motor says
#   temperature: none     # "reported" (default) | "none": NO over-temperature protection
# explicitly; the driver then warns at every configure. At configure each reading must lie in
# a room-temperature window (can_driver temperature_startup_min_c/max_c, 5..50 °C): a firmware
# that adds 40 °C fails there; set temperature_offset_c to what it adds.
#
# Firmware (per motor): "legacy" (V1.x/V2.x MIT framing, standard ids) or "v3" (the combined
# servo/MIT firmware many motors ship with today: extended ids). It selects the framing and the
# MIT ranges (table per model and firmware in exo_ros/canbus/specs.py). A motor answering in the
# other framing is named at start-up ("... answers with V3 frames; set motors.knee.firmware: v3").
# Optional per motor, when your firmware's ranges differ from the table or the table has none
# (AK70-10 on v3): p_max (rad), v_max (rad/s), t_max (N·m), symmetric (±value), from the motor's
# manual; they always win. V3 only: v3_speed_unit "deg_s10" (default) or "erpm10": confirm at
# bring-up against the derivative of the position.
#
# position_min/max (required per motor): the frame's mechanical range at the joint, rad. The
# zero offset must keep all of it inside the MIT frame's position field (±p_max at the motor),
# or the device file (and a calibration record) is refused: impedance targets there clamp.
#
# Homing: `exo_can zero --exoskeleton lab/exoskeleton.yaml` records the zeros beside the lab's
# copy (lab/exoskeleton.calibration.yaml). Once homed, add   calibration: "required"   under
# ros__parameters: a missing record is then an error at start, not the zero_offsets below.
/**:
  ros__parameters:
    bus:
      interface: "socketcan"   # socketcan | virtual | udp_multicast | any python-can interface
      channel: "can0"          # can0 on the device; vcan0 for the simulated suite
      bitrate: 1000000
    protocol: "ak_mit"
    joints: ["knee", "ankle"]
    motors:
      knee:
        can_id: 1
        model: "AK70-10"       # 25 N·m: the paper's 15 N·m motors cannot hold a 90 kg knee straight
        firmware: "legacy"     # legacy | v3 (no reported AK70-10 V3 range: v3 needs p/v/t_max)
        direction: 1
        zero_offset: 0.0       # motor rad at joint zero
        joint_gear: 1.0        # extra reduction between motor output and joint
        torque_scale: 1.0      # calibrated true torque / reported torque
        torque_limit: 25.0     # N·m at the joint; never above the motor's range
        temperature_offset_c: 0.0
        position_min: -0.1745  # rad (-10°): the frame's mechanical range at the joint; a
        position_max: 2.7925   # rad (160°)  reading outside it at start-up = lost zero: refused
      ankle:
        can_id: 2
        model: "AK60-6"        # 15 N·m, the paper's motor class
        firmware: "legacy"     # legacy | v3 (on v3 the AK60-6 spans ±12 N·m: torque_limit <= 12)
        direction: 1
        zero_offset: 0.0
        joint_gear: 1.0
        torque_scale: 1.0
        torque_limit: 15.0
        temperature_offset_c: 0.0
        position_min: -0.9599  # rad (-55°)
        position_max: 0.6981   # rad (40°)
