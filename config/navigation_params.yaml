# Parameters of the node graph for the navigation scenario (config/navigation.yaml).
#
#   ros2 run stl_pi2_ros simulator  --ros-args --params-file navigation_params.yaml
#   ros2 run stl_pi2_ros controller --ros-args --params-file navigation_params.yaml -r __ns:=/robot1
#   ros2 run stl_pi2_ros learner    --ros-args --params-file navigation_params.yaml
#
# Use scenario: navigation_noisy.yaml for the noisy variant. Doubles are written as 1.0.
# Only node and ROS settings live here; the method is the scenario file's (see
# consensus_params.yaml).
# Every node has `executor`: events (rclpy.experimental.EventsExecutor, where the rclpy has it)
# or single (the SingleThreadedExecutor). No /** section here: rcl applies a file's wildcard
# entries before its node entries, so one would also outrank the launch file's overrides.

# One simulator, or one per shard (/shard_0/simulator, ...).
/**/simulator:
  ros__parameters:
    executor: events
    scenario: navigation.yaml
    step_timeout: 5.0
    clock_every: 1             # dt = 0.05 s: /clock every step
    display_every: 1
    path_every: 20

/**/controller:
  ros__parameters:
    executor: events
    scenario: navigation.yaml
    use_sim_time: true
    display_every: 1

learner:
  ros__parameters:
    executor: events
    learning: central          # central | robots (each controller learns its robot's part)
    shards: 1                  # simulators the batch is split across (/shard_0, ...)
    scenario: navigation.yaml
    use_sim_time: true
    out_dir: ""                # empty: runs/navigation-ppc-s0
    run_id: 0
    startup_timeout: 30.0
    batch_timeout: 60.0
    max_retries: 2
    deploy: false
    deploy_pause: 1.0
