# Parameters of the node graph for the consensus scenario (config/consensus.yaml).
#
#   ros2 run stl_pi2_ros simulator  --ros-args --params-file consensus_params.yaml
#   ros2 run stl_pi2_ros controller --ros-args --params-file consensus_params.yaml -r __ns:=/robot1
#   ros2 run stl_pi2_ros learner    --ros-args --params-file consensus_params.yaml
#
# `scenario` is a path or a file name in the package's config/ directory; every node must load
# the same one. Doubles are written with a decimal point (rclpy does not turn 5 into 5.0).
#
# Only node and ROS settings live here. The method (K, N, base law, what is recorded, every
# PI^2 setting) is the scenario file's; the learner's seed, iterations, samples, base_law and
# record_every differ from it only when given explicitly (a launch argument, -p, or a line
# added here), and the run's summary.json says where each setting came from.
# Every node has `executor`: events (rclpy.experimental.EventsExecutor, where the rclpy has it)
# or single (the SingleThreadedExecutor). No /** section here: rcl applies a file's wildcard
# entries before its node entries, so one would also outrank the launch file's overrides.

# One simulator, or one per shard (/shard_0/simulator, ...).
/**/simulator:
  ros__parameters:
    executor: events
    scenario: consensus.yaml
    step_timeout: 5.0          # wall seconds for every robot's command of one step
    clock_every: 10            # publish /clock every 10 steps (0.1 s of sim time)
    display_every: 10          # /<robot>/pose of the display rollout every 10 steps
    path_every: 100            # /<robot>/path every 100 steps and at the end of a batch

# One controller per robot, started in the robot's namespace (/robot1/controller, ...);
# the robot is taken from the namespace unless `robot` is set.
/**/controller:
  ros__parameters:
    executor: events
    scenario: consensus.yaml
    use_sim_time: true
    display_every: 10          # /<robot>/cmd_vel of the display rollout every 10 steps

learner:
  ros__parameters:
    executor: events
    learning: central          # central | robots (each controller learns its robot's part)
    shards: 1                  # simulators the batch is split across (/shard_0, ...)
    scenario: consensus.yaml
    use_sim_time: true
    out_dir: ""                # empty: runs/consensus-ppc-s0
    run_id: 0                  # 0: random
    startup_timeout: 30.0
    batch_timeout: 120.0       # wall seconds for one try of a batch (101 x 1000 steps)
    max_retries: 2
    deploy: false              # true: keep running the final policy after training
    deploy_pause: 1.0
