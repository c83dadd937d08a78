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
        direction: 1
        zero_offset: 0.0
        joint_gear: 1.0
        torque_scale: 1.0
        torque_limit: 15.0
        temperature_offset_c: 0.0
        position_min: -0.9599  # rad (-55°)
        position_max: 0.6981   # rad (40°)
