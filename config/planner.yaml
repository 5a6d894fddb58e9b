# Default parameters of the `planner` node (nco2_planner); the node declares the same defaults.
# Use: planner --ros-args --params-file config/planner.yaml   (ros2 run nco2_ros planner ...)
# `/**/nco2_planner` matches the node in any namespace (e.g. -r __ns:=/robot1).
/**/nco2_planner:
  ros__parameters:
    p_f: 0.1                       # failure bound P_f, in (0, 1)
    kappa: 0.5                     # deterministic share of an edge cost, in [0, 1)
    num_samples: 100               # cost samples per edge (SAA check), [1, 1000]
    num_rollouts: 100              # paths per walk, [1, 1000]
    method: guided                 # guided (heatmap walk, then local search) | nco2 | baseline
    active_search_iterations: 50   # refined plan: descents (guided) / AS iterations (nco2) / walks (baseline); 0: off
    planning_time_limit: 1.0       # s from a trigger to the refined plan, [0, 60]; 0: off
    model_path: ''                 # heatmap weights; empty: the shipped nco2_ros/weights/nco2_fields.pt
    energy_per_meter: 1.0          # Wh/m, the unit of every energy input: budget [m] = energy / this
    battery_capacity_wh: 0.0       # Wh: battery_status percentage x this when charge is NaN; 0: unknown
    energy_uncertainty: 0.05       # battery_status: relative std of the energy, [0, 0.3]
    fuse_energy: false             # Kalman-fuse readings with the distance driven (new error per reading)
    learn_energy_model: true       # learn energy per meter and kappa per leg, plan with the predictive
    energy_rate_cv: 0.07           # learning: prior coefficient of variation of the energy per meter
    energy_kappa_sd: 0.15          # learning: prior sd of kappa (0: known)
    gauge_noise_wh: 0.0            # Wh, sd of one energy reading's error (learning; fuse_energy)
    gauge_correlation: 0.0         # fuse_energy, gauge_noise_wh > 0: AR(1) correlation of errors
    site_energy_wh: 0.0            # Wh a visit spends besides travel (learning: the prior's mean)
    calibration_file: ''           # learning: JSON of the learned model (read at configure, written per leg)
    battery_samples: 20            # battery_status: budget samples (normal quantiles), [1, 1000]
    max_input_age: 0.0             # s: older pose/depot/battery stamps are refused; 0: off
    default_reward: 1.0            # reward of a site whose marker text is no number >= 0
    max_sites: 200                 # most unvisited sites planned over, [1, 10000]
    arrival_radius: 1.0            # m: a site this close to the robot counts as visited
    goal_x: 0.0                    # m: goal (depot) while no depot_pose arrived, sites' frame
    goal_y: 0.0                    # m
    seed: 0                        # random seed of every plan, [0, 2^31 - 1]
    distance_source: euclidean     # map: geodesics on the `map` topic (refused until one arrives)
    robot_radius: 0.3              # m: map obstacles are inflated by this, [0, 10]
    occupied_threshold: 65         # map cells with occupancy >= this (0..100) are obstacles
    unknown_is_free: false         # drive through unknown (-1) map cells
    outside_is_occupied: true      # beyond the map's edge is an obstacle for inflation (as Nav2)
    snap_tolerance: 0.5            # m: points inside obstacles move this far at most, [0, 10]
    max_map_cells: 4000000         # larger maps are refused
    risk_policy: closed_loop       # closed_loop: risk over replans, measured under replanning | risk_budget | look_ahead | replan
    risk_margin: 0.1               # mission: share of P_f held back (first plan: 0.9 P_f), [0, 0.9]
    max_plan_risk: 0.0             # mission: cap of any plan's failure probability (0: P_f), [0, 1]
    autostart: true                # configure + activate at start; false: a lifecycle manager does
    route_resolution: 0.5          # m: most spacing of planned_path poses on a map, [0.01, 10]
