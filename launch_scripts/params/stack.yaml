# Parameters of every node (ROS 2 layout: one section per node name, or /** for all).
# run_stack.sh passes this file to each node; each reads its own section.
# Values here are the defaults; unknown keys are an error.
sim_node:
  ros__parameters:
    track: assets/tracks/multi_terrain.toml
    mode: realtime            # or lockstep (run_stack.sh --lockstep overrides)
    seed: 0
    publish_link_tf: true
    lockstep_warn_after_s: 5.0
    lockstep_republish_s: 0.5
    targets_timeout_s: 0.1     # realtime: no valid targets for this long -> the safe crouch
    terrain: ""               # a class name: a 40 m patch instead of the track
    ground_truth_lookahead_m: 0.0  # /terrain/ground_truth names the class this far ahead (0: under the base)
terrain_estimator:
  ros__parameters:
    mode: privileged          # or proprioceptive: the manifest's blind estimator on the robot's state
    manifest: policies/manifest.toml
    state_timeout_s: 0.1      # proprioceptive: how long /joint_states waits for its /imu and /odom
selector:
  ros__parameters:
    manifest: policies/manifest.toml
    dwell_s: 0.2
    republish_period_s: 1.0
    estimate_timeout_s: 0.5   # robot time without /terrain/estimate -> the default policy
    smoothing_s: 0.1          # proprioceptive estimates: smoothing of the class probabilities
    hysteresis: 0.2           # proprioceptive estimates: lead a new class needs over the current one
    min_confidence: 0.7       # proprioceptive estimates: below this smoothed probability the default policy serves
    filter_by: policy         # proprioceptive estimates: decide between the policies the classes select (policy) or the classes (class)
    selection: manifest       # manifest: the manifest's [selection] table, else each class's specialist; specialists: always the specialist
controller:
  ros__parameters:
    manifest: policies/manifest.toml
    policy: ""                # empty: follow /selector/active_policy
    cmd_timeout_s: 0.5
    state_timeout_s: 0.1
    max_abs_command: 10.0
    wait_for_command: false
    inference_threads: 1
    cpu_affinity: []          # cores of the controller process (run_stack.sh --rt-core K: [K], the others elsewhere)
    thread_priority: 0        # SCHED_FIFO priority 1..99 of the control loop; 0: the normal scheduler
    lock_memory: false        # mlockall: no page faults in the loop
    warm_up_lead_s: 0.001     # run the policy once this long before the next state is due (caches warm); 0: off
bag_recorder:
  ros__parameters:
    topics: [/clock, /joint_states, /imu, /odom, /tf, /tf_static, /robot_description, /terrain/markers,
             /terrain/ground_truth, /terrain/estimate, /selector/active_policy, /joint_targets, /cmd_vel,
             /diagnostics]
    split_period_s: 2.0
