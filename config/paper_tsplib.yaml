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
