flexmanip_sim:
  n_segments: 20
  growth: 1.2
  link_density: null
  damping_time: 0.0002
  armature: 2.0e-08
  timestep: 0.0
  max_timestep: 0.0002
  eq_timeconst: 0.0
  settle_time: 1.5
  scenario: gentle
  duration: 22.0
  hands_off: 1.5
  ramp: 1.5
  seed: 11
  twist_frame: body
  storage: mcap
  epoch: 1700000000.0
  truth: true
  truth_input_stride: 1
  truth_mocap_stride: 1
  sensors:
    mocap_rate: 240.0
    ft_rate: 1000.0
    pose_pos_sigma: 0.0002
    pose_rot_sigma_deg: 0.05
    marker_sigma: 0.0002
    twist_half_window: 3
    input_force_sigma: 0.02
    input_torque_sigma: 0.0005
    input_force_bias:
    - 0.15
    - -0.22
    - 0.27
    input_torque_bias:
    - 0.002
    - -0.003
    - 0.0015
    contact_force_sigma: 0.02
    contact_torque_sigma: 0.0005
    mocap_delay:
    - 0.003
    - 0.008
    ft_delay:
    - 0.0005
    - 0.001
    noise_scale: 1.0
    occlusion: false
    occlusion_rate: 0.6
    occlusion_duration:
    - 0.02
    - 0.2
