# The device on CiA 402 servo drives over CANopen (maxon EPOS4, Copley, Elmo, Technosoft,
# Nanotec, ...) instead of AK motors: the same joints, limits and safety behaviour; read by
# can_driver, sim_plant and exo_sim --protocol cia402 as given. See config/exoskeleton.yaml for
# the fields every protocol shares (direction, zero_offset, joint_gear, position_min/max, ...).
#
# Per drive: can_id is the CANopen node id (1..127); eds its object dictionary (EDS or DCF,
# relative to this file; the shipped generic one describes the objects the driver uses);
# rated_torque_nm the drive's motor rated torque 0x6076 (every torque object is per mille of
# it: the driver reads 0x6076 at configure and refuses a mismatch); t_max the drive's peak
# torque at its output (N·m); counts_per_rad the position actual 0x6064 per rad at the drive
# output (encoder increments x its gearbox / 2 pi), velocity_units_per_rad_s the velocity
# actual 0x606C per rad/s (default counts_per_rad: increments/s); mode 10 (cyclic synchronous
# torque, the default: SYNC at the driver's rate) or 4 (profile torque, drives without CST).
# The driver writes at configure: 0x6060 mode, 0x6072 max torque (min of torque_limit and the
# patient's max_effort), the PDO mapping, heartbeats 0x1017 (50 ms) / 0x1016 (host timeout
# 150 ms) and 0x6007 = 1 (fault when the host goes silent). On the drive itself set the node
# id, the bit rate and the motor/encoder parameters with the vendor's tool.
/**:
  ros__parameters:
    bus:
      interface: "socketcan"
      channel: "can0"
      bitrate: 1000000
    protocol: "cia402"
    joints: ["knee", "ankle"]
    motors:
      knee:
        can_id: 1              # CANopen node id
        model: "cia402"
        rated_torque_nm: 10.0  # 0x6076 = 10000 mN·m (the shipped EDS's default)
        t_max: 30.0            # N·m peak at the drive output
        counts_per_rad: 651.8986469044033  # 4096 increments per turn
        mode: 10               # cyclic synchronous torque
        direction: 1
        zero_offset: 0.0
        joint_gear: 1.0
        torque_scale: 1.0
        torque_limit: 25.0
        position_min: -0.1745
        position_max: 2.7925
      ankle:
        can_id: 2
        model: "cia402"
        rated_torque_nm: 10.0
        t_max: 30.0
        counts_per_rad: 651.8986469044033
        mode: 10
        direction: 1
        zero_offset: 0.0
        joint_gear: 1.0
        torque_scale: 1.0
        torque_limit: 15.0
        position_min: -0.9599
        position_max: 0.6981
