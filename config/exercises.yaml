# Therapy exercises for the master_leg node (source: trajectory): passive-motion therapy and
# simulation. Select one with `-p exercise:=NAME`; another file with `-p exercises_file:=PATH`.
# Validated by exo_ros.master.trajectory.load_exercises; at start-up the chosen exercise (after
# rom_scale and offset.*) is sampled against the patient's joint_limits (position and velocity).
#
# Anatomical angles: knee = flexion (0 straight, + flexed), ankle = dorsiflexion (0 = foot at a
# right angle, + toes up). Every angle key takes radians (`centre: 0.785`) or degrees with a
# `_deg` suffix (`centre_deg: 45`), not both. Times in s, frequencies in Hz.
#
# Each exercise gives one profile per joint (`knee:` and `ankle:`), each with a `type`:
#   hold:     position                                   constant pose
#   sine:     amplitude, centre, frequency_hz,           centre + r(t)·amplitude·sin(2π f t + phase);
#             phase (0), ramp_s (0)                      r ramps 0 → 1 over ramp_s (quintic), so the
#                                                        motion starts at rest at the centre
#   min_jerk: start, waypoints: [{position, duration_s,  minimum-jerk moves (zero velocity and
#             hold_s (0)}, ...], repeat (false)          acceleration at every waypoint); repeat
#                                                        loops and needs the last waypoint = start
#   gait:     cadence_spm, min, max (defaults: knee      stylised normal-gait pattern (Fourier fit,
#             5..60°, ankle -15..10°), phase_cycles (0),  see GAIT_SERIES), stride = 120/cadence s,
#             ramp_s (0)                                 ramped in about its mean like sine
#   chirp:    amplitude, centre, f_start_hz (0.1),       logarithmic sweep f_start → f_end over
#             f_end_hz (2.0), sweep_s (60), ramp_s (3)   sweep_s, ramped in and out, then holds
#                                                        the centre (the report's frequency
#                                                        response)
exercises:
  knee_sine_20deg_0p5hz:
    description: "Knee flexion/extension ±20° about 45° at 0.5 Hz, ankle held neutral"
    knee: {type: sine, amplitude_deg: 20.0, centre_deg: 45.0, frequency_hz: 0.5, ramp_s: 2.0}
    ankle: {type: hold, position_deg: 0.0}

  knee_ankle_sine:
    description: "Knee ±15° about 40° and ankle ±10° about -5°, in phase, 0.25 Hz"
    knee: {type: sine, amplitude_deg: 15.0, centre_deg: 40.0, frequency_hz: 0.25, ramp_s: 4.0}
    ankle: {type: sine, amplitude_deg: 10.0, centre_deg: -5.0, frequency_hz: 0.25, ramp_s: 4.0}

  sit_to_extend_min_jerk:
    description: "Seated knee extension 90° → 10° and back (4 s moves, 2 s holds), ankle follows"
    knee:
      type: min_jerk
      start_deg: 90.0
      repeat: true
      waypoints:
        - {position_deg: 10.0, duration_s: 4.0, hold_s: 2.0}
        - {position_deg: 90.0, duration_s: 4.0, hold_s: 2.0}
    ankle:
      type: min_jerk
      start_deg: 0.0
      repeat: true
      waypoints:
        - {position_deg: -10.0, duration_s: 4.0, hold_s: 2.0}
        - {position_deg: 0.0, duration_s: 4.0, hold_s: 2.0}

  identify_slow_sweeps:
    description: "For exo_model identify: slow knee 40..90°, ankle -20..10° sweeps, varied speed, holds"
    knee:
      type: min_jerk
      start_deg: 60.0
      repeat: true
      waypoints:
        - {position_deg: 90.0, duration_s: 6.0, hold_s: 1.5}
        - {position_deg: 40.0, duration_s: 6.0, hold_s: 1.5}
        - {position_deg: 90.0, duration_s: 4.0, hold_s: 1.5}
        - {position_deg: 60.0, duration_s: 2.5, hold_s: 1.5}
    ankle:
      type: min_jerk
      start_deg: 0.0
      repeat: true
      waypoints:
        - {position_deg: -20.0, duration_s: 5.0, hold_s: 1.5}
        - {position_deg: 10.0, duration_s: 6.0, hold_s: 1.5}
        - {position_deg: 0.0, duration_s: 2.5, hold_s: 1.5}

  gait_like:
    description: "Stylised gait pattern at therapy speed: 24 steps/min (5 s stride), 5 s ramp"
    knee: {type: gait, cadence_spm: 24.0, ramp_s: 5.0}
    ankle: {type: gait, cadence_spm: 24.0, ramp_s: 5.0}

  chirp:
    description: "Frequency response: knee ±3° about 70° and ankle ±3° about -5°, log sweep 0.1 → 2 Hz in 60 s (run exo_sim --duration 66)"
    knee: {type: chirp, amplitude_deg: 3.0, centre_deg: 70.0, f_start_hz: 0.1, f_end_hz: 2.0, sweep_s: 60.0, ramp_s: 3.0}
    ankle: {type: chirp, amplitude_deg: 3.0, centre_deg: -5.0, f_start_hz: 0.1, f_end_hz: 2.0, sweep_s: 60.0, ramp_s: 3.0}

  hold:
    description: "Hold a relaxed pose: knee 30° flexed, ankle neutral"
    knee: {type: hold, position_deg: 30.0}
    ankle: {type: hold, position_deg: 0.0}
