# The device: CAN bus, motor models and ids, joint <-> motor mapping. Separate from the patient
# files (config/patients/): one device, many patients. Read by can_driver, sim_plant, master_leg
# and exo_controller with --ros-args --params-file; validated by exo_ros.device.
#
# Sign and zero: joint = direction * (motor - zero_offset) / joint_gear, in anatomical joint
# angles (knee flexion, ankle dorsiflexion). Check both on the bench before strapping anyone in.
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
