# Estimator params for the simulated bag occluded_noisy (written by flexmanip-simulate from config/paper_rig.yaml).
/**:
  ros__parameters:
    body:
      mass: 1.377
      size:
      - 0.171
      - 0.121
      - 0.11
      inertia:
      - 0.0041
      - 0.0
      - 0.0
      - 0.0
      - 0.0061
      - 0.0
      - 0.0
      - 0.0
      - 0.0068
      first_moment:
      - 0.0
      - 0.0
      - 0.0
    link:
      length: 0.252
      diameter: 0.008
      flexural_rigidity: 0.00068
      mode_shape: tensioned
      axial_shortening: exact
      mass: 0.0152
    contact_point:
      auto: false
      position:
      - 0.0
      - 0.0
      - 0.307
      auto_samples: 100
    input_ft:
      pose_in_body:
      - 0.0
      - 0.0
      - -0.085
      - 0.0
      - 0.0
      - 0.0
      - 1.0
    markers:
      arclengths:
      - 0.252
      - 0.126
    gravity:
    - 0.0
    - 0.0
    - -9.81
    frames:
      world: world
      body: body
    topics:
      body_pose: /flexmanip/body/pose
      body_twist: /flexmanip/body/twist
      markers: /flexmanip/arm/markers
      input_wrench: /flexmanip/input_wrench
      estimate: /flexmanip/contact_wrench/estimate
    max_input_age: 0.05
    qos:
      inputs: sensor_data
      depth: 100
      estimate_depth: 100
    executor: single
    tare:
      window: 0.5
    diagnostics:
      period: 1.0
      hardware_id: flexmanip
      residual_warn: 0.01
      cond_warn: 100000000.0
      reject_warn: 0.05
    log:
      throttle: 2.0
    estimator:
      input_ft_frame: handle_ft
      twist_cutoff: 10.0
      ab_rate_cutoff: 15.0
      ab_rate_model: ca
      q_eps: 0.001
      marker_residual_max: 0.005
      quat_norm_tol: 0.01
      future_tolerance: 0.5
      time_reset_threshold: 1.0
      position_max: 100.0
      linear_velocity_max: 20.0
      angular_velocity_max: 50.0
      force_max: 2000.0
      torque_max: 200.0
      cond_max: 10000000000.0
      ab_noise_ref: 0.0004
      lag_pose: 0.0
      lag_twist: 0.0
      lag_markers: 0.0
      buffer_size: 512
    contact:
      normal:
      - 0.0
      - 0.0
      - 1.0
      friction_coefficient: 0.0
      margin_warn: 0.5
    visualization:
      enabled: true
      rate: 30.0
