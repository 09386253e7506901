# The seed paper's rig (UTS Data Arena mock-up) for the node `contact_force_estimator`.
#
#   ros2 run flexmanip_estimator contact_force_estimator --ros-args \
#       --params-file install/flexmanip_estimator/share/flexmanip_estimator/config/paper_rig.yaml
#
# Names and meanings are those of docs/interfaces.md; every parameter with its unit,
# range and default is in flexmanip_estimator/params.py (test/test_params_paper_rig.py checks that
# this file matches it). Parameters left out take their defaults, e.g. the estimator.* group.
# Copy this file for your rig and put your numbers in.
#
# --- Remapping the inputs to common drivers ---------------------------------------------------
# vrpn_mocap (https://github.com/alvinsunyixiao/vrpn_mocap) publishes, per tracked body <name>,
# geometry_msgs/PoseStamped on /vrpn_mocap/<name>/pose and geometry_msgs/TwistStamped on
# /vrpn_mocap/<name>/twist (frame_id = its `frame_id` parameter, default "world"; the twist is in
# world axes, which the node honours from frame_id). The link markers (PoseArray) come from your own
# marker publisher. An ATI Net F/T driver publishes geometry_msgs/WrenchStamped, e.g. on
# /netft_data (frame_id = its sensor frame: set estimator.input_ft_frame to it). Either set topics.*:
#
#   /**:
#     ros__parameters:
#       topics:
#         body_pose: /vrpn_mocap/flexmanip_body/pose
#         body_twist: /vrpn_mocap/flexmanip_body/twist
#         input_wrench: /netft_data
#       estimator:
#         input_ft_frame: netft_sensor   # the frame_id the F/T driver stamps its messages with
#
# or remap on the command line (the remap applies to the topic names the node subscribes to):
#
#   ros2 run flexmanip_estimator contact_force_estimator --ros-args --params-file paper_rig.yaml \
#       -r /flexmanip/body/pose:=/vrpn_mocap/flexmanip_body/pose \
#       -r /flexmanip/body/twist:=/vrpn_mocap/flexmanip_body/twist \
#       -r /flexmanip/input_wrench:=/netft_data
#
# A best-effort driver connects to the default qos.inputs: sensor_data; keep that unless every
# publisher is reliable.
/**:  # every node of this params file's command line, under any namespace
  ros__parameters:
    body:
      mass: 1.377                       # kg, m_r of the rigid body
      size: [0.171, 0.121, 0.110]       # Lx, Ly, Lz in m; the link root is at [0, 0, Lz/2]
      inertia: [0.0041, 0.0, 0.0, 0.0, 0.0061, 0.0, 0.0, 0.0, 0.0068]  # 3x3 row-major, kg m^2, about the body origin
      first_moment: [0.0, 0.0, 0.0]     # m_r * CoM offset, kg m (0: body origin at the centre of mass)
    link:
      length: 0.252                     # L_a, m
      diameter: 0.008                   # m
      flexural_rigidity: 6.8e-4         # EI, N m^2
      # The paper's model is mode_shape: clamped_free with axial_shortening: second_order (eq. 5).
      # Hanging under the stand this link carries ~13.7 N and is tension-dominated: the cantilever mode
      # then overstates the link's axial shortening by 15 %, and eq. (5)'s truncation turns the chord's
      # tan(theta) into sin(theta) at large bending. On the MuJoCo reference rig these two cost 0.2-1.2 N
      # RMSE (docs/model.md); the two options below fix them.
      mode_shape: tensioned             # assumed first mode phi(s): clamped_free | cubic | tensioned
      axial_shortening: exact           # second_order (paper, eq. 5) | exact (inextensible to all orders)
      mass: 0.0152                      # kg, the link's distributed mass (an end-effector: link.tip_mass); its weight
                                        # and inertia (link.inertia, default true) enter the model; the paper neglects both
    contact_point:
      auto: false                       # true: mean tip marker over the first `auto_samples`
      position: [0.0, 0.0, 0.307]       # P_C in world, m
      auto_samples: 100
    input_ft:
      pose_in_body: [0.0, 0.0, -0.085, 0.0, 0.0, 0.0, 1.0]  # x y z qx qy qz qw of the handle F/T frame in body
    markers:
      arclengths: [0.252, 0.126]        # s of poses[0], poses[1], ... along the link, m (tip first)
    gravity: [0.0, 0.0, -9.81]          # m/s^2, world
    frames:
      world: world
      body: body
    output_frame: world                 # axes of the estimate: world | body (frame_id frames.body, R^T lambda)
    topics:
      body_pose: /flexmanip/body/pose            # geometry_msgs/PoseStamped, world
      body_twist: /flexmanip/body/twist          # geometry_msgs/TwistStamped, body or world (frame_id decides)
      markers: /flexmanip/arm/markers            # geometry_msgs/PoseArray, world; NaN = occluded
      input_wrench: /flexmanip/input_wrench      # geometry_msgs/WrenchStamped, handle F/T frame
      estimate: /flexmanip/contact_wrench/estimate  # out: WrenchStamped, world, force = lambda, torque = 0
    max_input_age: 0.05                 # s; no estimate while pose/twist/markers are older (run-time changeable)
    # --- node (QoS, ~/tare, /diagnostics, logging) -------------------------------------------
    executor: single                    # single (SingleThreadedExecutor + drain; the only choice, docs/benchmark.md)
    qos:
      inputs: sensor_data               # sensor_data (best effort) | reliable
      depth: 100                        # keep-last depth of each input subscription (rides out ~0.1 s stalls at 1 kHz)
      estimate_depth: 100               # keep-last depth of the reliable estimate publisher
    tare:
      window: 0.5                       # s, averaging window of ~/tare (handle unloaded, rig at rest)
    diagnostics:
      period: 1.0                       # s, /diagnostics period
      hardware_id: flexmanip            # hardware_id of the DiagnosticStatus entries
      residual_warn: 0.01               # m, WARN above this RMS marker-fit residual
      cond_warn: 1.0e+8                 # WARN above this condition number of the solve
      reject_warn: 0.05                 # WARN above this fraction of rejected messages per period
    log:
      throttle: 2.0                     # s between repeated warnings of the same kind
    # --- ~/contact_state and ~/visualization (docs/interfaces.md) ----------------------------
    contact:
      normal: [0.0, 0.0, 1.0]           # outward normal of the contact surface, world. This rig hangs from the
                                        # stand's underside ([0, 0, -1]): F_n < 0, an attachment, not friction
      friction_coefficient: 0.0         # mu; 0: no friction-cone margin
      margin_warn: 0.5                  # N, WARN when mu > 0 and the margin falls below this
    visualization:
      enabled: true                     # ~/visualization MarkerArray (RViz: the link, markers, P_C, forces)
      rate: 30.0                        # Hz at most, by estimate stamp
