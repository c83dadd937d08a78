# sim_plant: the simulated slave leg and its AK motors behind a CAN bus (exo_ros.nodes.sim_plant).
# Load together with a patient file, and point the bus at the simulated suite's channel:
#   ros2 run exo_ros sim_plant --ros-args --params-file config/sim_plant.yaml \
#     -p patient_file:=config/patients/subject2_65kg_170cm.yaml -p bus.channel:=vcan0
# The bus and the motors come from config/exoskeleton.yaml (bus.* parameters override it).
# `ros2 param describe /sim_plant <name>` gives each parameter's meaning and range.
sim_plant:
  ros__parameters:
    rate_hz: 1000.0                # RK4 step and bus polling rate, dt = 1/rate_hz
    publish_rate_hz: 100.0         # /sim/joint_states (true plant state)
    plant:
      mass_scale: 1.0              # plant masses / patient file's: model error (0.5 .. 2.0)
      # initial_knee: 1.5708       # rad; default: the leg at rest with zero torque (~96°)
      # initial_ankle: -0.75       # rad; default: the relaxed foot on its passive stop (~-43°)
      passive_limits: true         # anatomical stops: a relaxed foot hangs plantarflexed
      passive_min:                 # rad
        knee: -0.0873              # -5°
        ankle: -0.7330             # -42°
      passive_max:
        knee: 2.618                # 150°
        ankle: 0.4363              # 25°
      encoder_noise_std: 0.0       # motor rad, Gaussian, on the reported position only
      seed: 0
      coulomb_friction:            # N·m, smoothed with tanh (viscous friction: patient file)
        knee: 0.0
        ankle: 0.0
      coulomb_velocity: 0.05       # rad/s tanh smoothing (raised automatically if too stiff)
      max_catch_up: 50             # most steps per callback after a stall (~1 ms); rest skipped
      latency_s: 0.0               # added to every reply (dynamic)
    fault:                         # dynamic: ros2 param set /sim_plant fault.knee.drop_replies true
      knee:
        drop_replies: false
        freeze_encoder: false
        temperature_c: -1.0        # °C reported; negative = the thermal model
        error_code: 0              # 0 none, 1 over-temp., 2 over-current, ... (fatal: no torque)
        latency_s: 0.0
        reply_dlc: 8               # 6 = firmware without temperature and error bytes
      ankle:
        drop_replies: false
        freeze_encoder: false
        temperature_c: -1.0
        error_code: 0
        latency_s: 0.0
        reply_dlc: 8
