"""
Print the closed loop's front from ``front.jsonl``: reward at the truth against failure when wrong.

One row per variant tried and case, in the order first recorded: reward (mission failure) at
the configured truth and for robots drawn from the prior, mission failure / P_f for a robot
1.2x and 1.3x as costly and for kappa 0.2.

    .venv/bin/python benchmarks/results/energy/closed_doubt/front_table.py
"""

import json
from pathlib import Path

TRUTHS = ('config', 'prior', 'x1.2', 'x1.3', 'kappa0.2')


def main() -> None:
    rows: dict[tuple[str, str], dict[str, dict]] = {}
    for line in (Path(__file__).parent / 'front.jsonl').read_text().splitlines():
        record = json.loads(line)
        rows.setdefault((record['case'], record['label']), {})[record['truth']] = record
    print('| case | variant | config reward (failure) | prior reward (failure) | '
          'x1.2 failure / P_f | x1.3 failure / P_f | kappa0.2 failure / P_f |')
    print('|---|---|---|---|---|---|---|')
    for (case, label), by_truth in rows.items():
        cells = []
        for truth in TRUTHS:
            record = by_truth.get(truth)
            if record is None:
                cells.append('')
            elif truth in ('config', 'prior'):
                cells.append(f"{record['reward_mean']:.2f} ({record['failure_rate']:.3f})")
            else:
                cells.append(f"{record['failure_rate'] / record['p_f']:.2f} "
                             f"({record['reward_mean']:.2f})")
        print(f'| {case} | {label} | ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    main()
