# The paper's TSPLIB benchmark (Table I): budget = optimal tour / 2, and its reported figures
# (reward R, failure F, total time t in seconds) on a 12-core MacBook Pro M2.
instances:
  berlin52: {budget: 3771, as_iterations: 50}
  st70: {budget: 337, as_iterations: 50}
  eil101: {budget: 314, as_iterations: 50}
  ch150: {budget: 3264, as_iterations: 50}
  tsp225: {budget: 1958, as_iterations: 100}
  a280: {budget: 1289, as_iterations: 100}
paper:
  # instance: {p_f: [baseline R, baseline t, N(CO)2+AS R, N(CO)2+AS t]}
  berlin52: {0.1: [12.81, 0.04, 16.42, 3.00], 0.05: [12.24, 0.04, 14.98, 3.14]}
  st70: {0.1: [13.30, 0.06, 16.91, 4.20], 0.05: [12.52, 0.05, 16.51, 4.11]}
  eil101: {0.1: [22.43, 0.08, 32.23, 6.31], 0.05: [21.53, 0.07, 31.44, 6.87]}
  ch150: {0.1: [35.39, 0.11, 42.23, 11.55], 0.05: [34.91, 0.11, 41.71, 11.64]}
  tsp225: {0.1: [54.79, 0.18, 69.79, 31.35], 0.05: [53.86, 0.18, 68.29, 31.44]}
  a280: {0.1: [63.21, 0.23, 79.43, 57.69], 0.05: [62.41, 0.26, 75.93, 61.90]}
paper_failure:
  # instance: {p_f: [baseline F, N(CO)2+AS F]}, 10,000-sample Monte Carlo estimates
  berlin52: {0.1: [0.09, 0.08], 0.05: [0.05, 0.05]}
  st70: {0.1: [0.07, 0.10], 0.05: [0.05, 0.05]}
  eil101: {0.1: [0.11, 0.10], 0.05: [0.06, 0.05]}
  ch150: {0.1: [0.06, 0.08], 0.05: [0.03, 0.05]}
  tsp225: {0.1: [0.10, 0.11], 0.05: [0.06, 0.06]}
  a280: {0.1: [0.10, 0.09], 0.05: [0.05, 0.05]}
paper_milp:
  # instance: {p_f: [R, F, t]}: SAA-MILP, best of 5 runs with a 600 / 900 / 1200 s limit by
  # size; t is the time to the best solution found
  berlin52: {0.1: [16.57, 0.10, 56], 0.05: [15.91, 0.06, 22]}
  st70: {0.1: [16.54, 0.14, 216], 0.05: [15.93, 0.07, 333]}
  eil101: {0.1: [32.99, 0.13, 736], 0.05: [32.51, 0.08, 326]}
  ch150: {0.1: [43.11, 0.16, 452], 0.05: [43.85, 0.11, 738]}
  tsp225: {0.1: [61.01, 0.11, 704], 0.05: [61.46, 0.10, 370]}
  a280: {0.1: [62.25, 0.09, 836], 0.05: [58.22, 0.05, 939]}
