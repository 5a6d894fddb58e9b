"""
SAA-MILP optimizer bias: the exact failure of SAA-MILP paths with Q = 100 versus 500 samples.

Small random graphs (9 vertices, budget 2, P_f 0.1) that HiGHS solves to optimality with
Q = 100: the SAA optimum exploits its samples, so some of these paths break P_f when
their failure is computed exactly; more samples restore compliance.

    .venv/bin/python benchmarks/milp_bias.py   (~5 min; writes results/milp_bias.txt)
"""

from pathlib import Path

from nco2_ros import MaxRuntime, solve, SolveParams
from nco2_ros.instances.generate import random_problem

GRAPHS = 6
P_F = 0.1


def main() -> None:
    lines = []
    for samples in (100, 500):
        runs = []
        for seed in range(GRAPHS):
            problem = random_problem(9, seed=seed, budget=2.0, p_f=P_F)
            result = solve(problem, SolveParams(method='milp', milp_samples=samples),
                           MaxRuntime(30), seed=seed)
            runs.append((result.stats.milp.status[:7], round(result.reward, 2),
                         round(result.failure, 3)))
        over = sum(failure > P_F for _, _, failure in runs)
        lines.append(f'Q={samples}: {over}/{GRAPHS} break P_f={P_F}; {runs}')
        print(lines[-1], flush=True)
    output = Path(__file__).parent / 'results' / 'milp_bias.txt'
    output.write_text('(status, reward, exact failure) per graph, 30 s limit\n'
                      + '\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
